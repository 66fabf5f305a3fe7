"""``python -m hyq_cosim.simulate``: the command lives in :mod:`hyq_cosim.commands.simulate`; this module only runs it."""
import sys

from hyq_cosim.commands._common import run
from hyq_cosim.commands.simulate import main

if __name__ == "__main__":
    sys.exit(run(main))
