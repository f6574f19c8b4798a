"""Play a trained Go1 policy: see ``pepc_warp/cli/play.py`` or ``--help``."""

import sys

from pepc_warp.cli.play import main

if __name__ == "__main__":
    sys.exit(main())
