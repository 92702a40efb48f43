"""`python -m gcs` is the `fxt` command."""
import sys

from gcs.cli.main import main

sys.exit(main())
