"""fxt: gcs package."""
