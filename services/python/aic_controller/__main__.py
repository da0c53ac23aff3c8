"""``python -m aic_controller``: a controller service of the example law
``py_pd`` (``aic_controller.example``), with the flags of
``argument_parser`` (``--help``)."""

from __future__ import annotations

from .cli import main
from .example import example_kinds

if __name__ == "__main__":
    main(example_kinds())
