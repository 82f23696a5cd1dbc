import sys

from agents.node import main

sys.exit(main())
