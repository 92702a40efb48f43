"""fxt: controllers package."""
