"""Geometric verification of retrieval candidates (between gspr.pipeline and gspr_service.store).

``geometry``: a place's compact local map and its byte encoding; ``register``: query -> candidate registration
with Open3D; ``verify``: re-ranking, the query's global pose and the ``confident | ambiguous | unknown`` verdict;
``calibrate``: thresholds from validation queries.
"""

from gspr.verify.geometry import (
    GeometryConfig,
    GeometryDecodeError,
    LocalMap,
    decode_geometry,
    encode_geometry,
    extract_geometry,
)
from gspr.verify.register import Registration, RegistrationConfig, register
from gspr.verify.verify import (
    Candidate,
    Match,
    Nearby,
    Verification,
    VerifiedHit,
    VerifyConfig,
    VerifyThresholds,
    verify,
)

__all__ = ["Candidate", "GeometryConfig", "GeometryDecodeError", "LocalMap", "Match", "Nearby", "Registration",
           "RegistrationConfig", "Verification", "VerifiedHit", "VerifyConfig", "VerifyThresholds",
           "decode_geometry", "encode_geometry", "extract_geometry", "register", "verify"]
