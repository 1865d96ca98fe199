"""``python -m roar.cli``: the same as the ``roar`` command (signal handlers first, see ``roar.__main__``)."""

from roar.__main__ import main

main()
