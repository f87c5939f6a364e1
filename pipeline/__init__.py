"""Pure terrain-classification algorithms of Halatci (MIT 2006): numpy in, numpy/dataclasses out.

Nothing in this package does network, recording or viewer I/O (a test enforces it); ``services/`` does.
"""

from pipeline.errors import PipelineError

__all__ = ["PipelineError"]
