"""The command-line programs (argparse wrappers over the library API); run as ``python -m hyq_cosim.NAME``."""
