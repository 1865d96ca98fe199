"""``python -m roar.cli``: the same as the ``roar`` command (signal handlers first: the top of ``roar.cli``)."""

from roar.__main__ import main

main()
