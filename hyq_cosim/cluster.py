"""``python -m hyq_cosim.cluster``: the command lives in :mod:`hyq_cosim.commands.cluster`; this module only runs it."""
import sys

from hyq_cosim.commands._common import run
from hyq_cosim.commands.cluster import main

if __name__ == "__main__":
    sys.exit(run(main))
