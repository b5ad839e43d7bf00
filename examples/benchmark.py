"""Time the closed-loop core: ``python examples/benchmark.py [--quick]`` (same as
``auv-formation bench``)."""

import sys

from auv_formation_env.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
