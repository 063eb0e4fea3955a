"""`python -m microbrl STAGE …`: the mbrl command line."""
import sys

from ._load import _native

sys.stdout.flush()
sys.exit(_native.cli_main(sys.argv[1:]))
