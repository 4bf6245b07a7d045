"""Pydantic message types: the contract between stages. Importing this registers them all."""

from schemas import audit, deploy, kinematics, optimize, robot, service, simulate, skeleton, tracks  # noqa: F401
from schemas.base import Payload, Provenance

__all__ = ["Payload", "Provenance"]
