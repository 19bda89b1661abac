"""``python -m formation_env.bench``: the same as ``formation-bench``."""

import sys

from formation_env.bench.cli import main

# The guard matters: worker processes are spawned and re-import the main module.
if __name__ == "__main__":
    sys.exit(main())
