"""The top layer: the ``kppaf`` command, the demo runner and the benchmark registry.

The only code of the project that prints, parses arguments, sets exit codes or imports the browser
packages (``kppaf_app``, ``kppaf_web``); the library below it takes arrays and returns arrays.
"""

from kppaf_core.cli.main import main

__all__ = ["main"]
