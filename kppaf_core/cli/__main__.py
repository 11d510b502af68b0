"""``python -m kppaf_core.cli``: the ``kppaf`` command (used by torchrun and the tests)."""

from kppaf_core.cli.main import main

raise SystemExit(main())
