"""The seed–flesh separation device of the seed paper as a differentiable simulation.

``geometry``: screen (hole pattern), inlet chute, shaft and helical scrapers with pads as SDFs of
the design (A speed r/min, B gap mm, C angle deg); ``separator``: configurations (``REDUCED``,
``FULL``), the device step (feeding, sieving, outlets, exact balance, seed loads), building, and
the driver hooks (``Separator.hooks`` for ``engine.run``); ``outcomes``: G1, G2 hard and smooth; ``io``: HDF5 + XDMF.
"""
from .geometry import (Design, Dimensions, HelicalScrapers, device_walls, make_design, validate_design,
                       with_design)
from .outcomes import outcomes, outcomes_numpy
from .separator import (CONFIGS, FULL, REDUCED, Separator, SeparatorConfig, build_custom, build_separator,
                        device_step, device_update, set_design)

__all__ = ["Design", "Dimensions", "HelicalScrapers", "device_walls", "make_design", "validate_design",
           "with_design", "outcomes", "outcomes_numpy", "CONFIGS", "FULL", "REDUCED", "Separator",
           "SeparatorConfig", "build_custom", "build_separator", "device_step", "device_update", "set_design"]
