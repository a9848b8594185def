"""clasp-perception: whole-shape estimates of partly seen objects, refined by robot contact.

Stages (one sub-package each): ``io`` (recorded logs), ``perception`` (RGBD → per-object voxel
grids), ``simulation`` (rendering synthetic scenes). Shared data types live in
:mod:`clasp_perception.types`.
"""

__version__ = "0.1.0"
