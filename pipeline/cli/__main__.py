"""``python -m pipeline.cli``: the same as the ``plantbake`` script."""
from pipeline.cli.main import main

main()
