"""``python -m aic_plant``: a plant service of the paper's SIMO benchmark,
with the flags of ``argument_parser`` (``--help``)."""

from __future__ import annotations

from .cli import main
from .example import simo_example

if __name__ == "__main__":
    main([simo_example()])
