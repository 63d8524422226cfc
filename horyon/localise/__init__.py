"""Localisers: full image + prompt → the object's box (oracle/user hints, whole image, the offline
self-localiser, GroundingDINO); options in :mod:`horyon.localise.config`."""

from horyon.localise.oracle import HintLocaliser, WholeImageLocaliser

__all__ = ["HintLocaliser", "WholeImageLocaliser"]
