"""A map's verification thresholds (gspr.verify.VerifyThresholds) over the API."""

from __future__ import annotations

from pydantic import BaseModel, Field


class VerificationThresholds(BaseModel):
    """Thresholds of the ``match`` verdict, calibrated on validation data (``gspr eval run --verify --calibrate``
    writes them as ``verify_thresholds.json``, which this body accepts as it is)."""

    unknown_fitness: float = Field(ge=0, le=1, description="best fitness below this: unknown (an unmapped place)")
    confident_fitness: float = Field(ge=0, le=1, description="best fitness at or above this can be confident")
    max_rmse_m: float = Field(gt=0, le=10, description="inlier RMSE above this is not confident (metres)")
    min_constraint: float = Field(ge=0, le=10, description=(
        "smallest translation eigenvalue of the point-to-plane information per inlier; below: a direction is "
        "unconstrained (a corridor, a flat road), not confident"))
    min_margin: float = Field(ge=0, le=1, description=(
        "fitness margin over any candidate that puts the query more than agree_m elsewhere"))
    agree_m: float = Field(gt=0, le=1000, description="estimated positions this close agree (metres)")
    source: str = Field("", max_length=500, description="where the numbers come from")
    stored: bool = Field(False, description="answers only: true when the map has its own, false for the defaults")
