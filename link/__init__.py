"""fxt: link package."""
