"""Successive-frame fusion (§4.4.1) on a bounded, rover-centred world grid."""
