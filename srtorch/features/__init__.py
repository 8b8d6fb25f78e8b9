"""Feature detection: Harris and the contrast invariant feature transform (CIFT, Gevrekci 2009 ch. II).

Front door: :func:`detect_keypoints` with ``method`` in :data:`DETECTORS`
(``"harris"``, ``"cift"`` = ``"cift_area"``, ``"cift_max"``).
"""

from srtorch.features.contrast_invariant import (
    CIFT,
    CIFTResponse,
    cift_response,
    contrast_stretch,
    default_centres,
    illumination_normalize,
    normalize_intensity,
)
from srtorch.features.detect import DETECTORS, cornerness, detect_keypoints, to_gray
from srtorch.features.harris import Harris, harris_response, harris_stack
from srtorch.features.nms import Keypoints, nms
from srtorch.features.structure_tensor import structure_tensor

__all__ = [
    "CIFT",
    "DETECTORS",
    "CIFTResponse",
    "Harris",
    "Keypoints",
    "cift_response",
    "contrast_stretch",
    "cornerness",
    "default_centres",
    "detect_keypoints",
    "harris_response",
    "harris_stack",
    "illumination_normalize",
    "nms",
    "normalize_intensity",
    "structure_tensor",
    "to_gray",
]
