"""``fxt tui``: the operator's Textual dashboard over a flight engine.

The only package of the project that imports textual (tests/test_architecture.py). The engine flies
in a child process (``--engine process``, default: gcs.engine_process) or in a thread of this one
(``--engine thread``); the dashboard polls its snapshot at 10 Hz and redraws plots at 2 Hz.
"""

__all__ = ["FxtApp", "add_tui_arguments", "run_tui"]


def __getattr__(name: str):
    if name == "FxtApp":
        from gcs.tui.app import FxtApp

        return FxtApp
    if name in ("add_tui_arguments", "run_tui"):
        from gcs.tui import cli

        return getattr(cli, name)
    raise AttributeError(name)
