"""The root exception of ``pipeline``: bad arguments raise ``ValueError``; everything else derives from this."""


class PipelineError(Exception):
    """Root of the errors the pipeline raises for bad data (not for bad arguments, which are ``ValueError``)."""


class ModelMismatchError(PipelineError):
    """A trained model does not fit the features or classes it is asked to work on."""
