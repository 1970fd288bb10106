"""``python -m service.cli ...``: the same command as the ``persona`` script."""

from service.cli import main

main()
