"""``python -m hyq_cosim.trial``: the command lives in :mod:`hyq_cosim.commands.trial`; this module only runs it."""
import sys

from hyq_cosim.commands._common import run
from hyq_cosim.commands.trial import main

if __name__ == "__main__":
    sys.exit(run(main))
