"""`python -m gcs` is the `fxt` command."""
import sys

from gcs.cli import main

sys.exit(main())
