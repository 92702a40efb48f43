"""``python -m gcs.campaign``: the same as ``fxt campaign``."""

import sys

from gcs.campaign.cli import main

if __name__ == "__main__":
    sys.exit(main())
