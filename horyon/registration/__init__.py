"""Robust rigid registration of 3D correspondences: :func:`register` (methods ``kabsch``,
``ransac``, ``sc2``, ``cliques``) returning a :class:`RegistrationResult`."""

from horyon.registration.api import METHODS, register
from horyon.registration.cliques import CliqueOptions
from horyon.registration.kabsch import weighted_kabsch
from horyon.registration.ransac import RansacOptions
from horyon.registration.result import RegistrationResult
from horyon.registration.sc2 import SC2Options

__all__ = ["CliqueOptions", "METHODS", "RansacOptions", "RegistrationResult", "SC2Options", "register", "weighted_kabsch"]
