"""Train a Go1 policy (PPO, rsl-rl) on Newton: see ``pepc_warp/cli/train.py`` or ``--help``."""

import sys

from pepc_warp.cli.train import main

if __name__ == "__main__":
    sys.exit(main())
