"""The tools: ``train``, ``synth``, ``info``, ``certs``, ``pds-info``."""
