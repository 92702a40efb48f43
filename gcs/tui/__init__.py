"""``fxt tui``: the operator's Textual dashboard over a flight engine (:mod:`gcs.tui.app`).

The only package of the project that imports textual (tests/test_architecture.py). The engine flies
in a child process (``--engine process``, default: :mod:`gcs.engine.process`) or in a thread of this
one (``--engine thread``); the dashboard polls its snapshot at 10 Hz and redraws plots at 2 Hz.
Flags and entry point: :mod:`gcs.cli.tui`.
"""
