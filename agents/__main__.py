import logging
import sys

from agents.node import main
from swarm.core.choices import ExitCode, Role
from swarm.shell.runtime import UsageError

try:
    sys.exit(main())
except UsageError as err:  # a child of `swarm up`/`swarm add`: its stderr is its log
    logging.getLogger(Role.AGENT).error("%s", err)
    sys.exit(ExitCode.USAGE)
