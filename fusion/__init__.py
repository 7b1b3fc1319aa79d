"""Pure maths on arrays: geodesics, nearly cubic splines on SO(3) and Sᵐ, smoothing.

No I/O and no CAN here; `ingest` produces the sample containers, `replay` consumes results.
"""

from ._samples import OrientationSamples, RateSamples

__all__ = ["OrientationSamples", "RateSamples"]
