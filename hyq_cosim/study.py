"""``python -m hyq_cosim.study``: the command lives in :mod:`hyq_cosim.commands.study`; this module only runs it."""
import sys

from hyq_cosim.commands._common import run
from hyq_cosim.commands.study import main

if __name__ == "__main__":
    sys.exit(run(main))
