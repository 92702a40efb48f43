"""The ``fxt`` command line: all argparse of the project lives here, and nothing outside imports it
(``gcs.__main__`` and the console script aside). :mod:`gcs.cli.main` builds the parser, one module
per command adds its flags and runs it, :mod:`gcs.cli.common` holds the shared flag groups."""
