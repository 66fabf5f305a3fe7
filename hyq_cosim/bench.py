"""``python -m hyq_cosim.bench``: the command lives in :mod:`hyq_cosim.commands.bench`; this module only runs it."""
import sys

from hyq_cosim.commands._common import run
from hyq_cosim.commands.bench import main

if __name__ == "__main__":
    sys.exit(run(main))
