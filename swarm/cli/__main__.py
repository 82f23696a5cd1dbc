import sys

from swarm.cli.parser import main

sys.exit(main())
