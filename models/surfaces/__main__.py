"""``python -m palpate.models.surfaces``: the table of the registered surfaces."""

from palpate.models.surfaces.registry import _main

_main()
