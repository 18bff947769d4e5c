"""Configuration of slide images and of the descriptor library.

Defaults are the paper's: 10 m of travel for the axis, 5 m for the points,
20 x 20 x 1 bins, stability ratio 40, depth gate 3.5 m.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class SlideImageConfig(BaseModel):
    """How slide images are computed."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    radial_bins: int = Field(20, ge=1, le=256, description="bins in distance from the axis")
    roll_bins: int = Field(20, ge=1, le=360, description="bins in roll angle around the axis")
    along_bins: int = Field(1, ge=1, le=64, description="bins along the axis")
    max_radius_m: float = Field(
        8.0, gt=0, description="outer edge of the last radial bin; points beyond are not binned"
    )
    axis_window_m: float = Field(10.0, gt=0, description="travel whose scan centres give the axis")
    descriptor_window_m: float = Field(5.0, gt=0, description="travel whose points are binned")
    min_stability_ratio: float = Field(
        40.0, ge=1.0, description="lambda0 / lambda1 below this marks a descriptor unstable"
    )
    resample: bool = Field(True, description="resample each scan from its centre (paper Fig. 2)")
    resample_points: int = Field(180, ge=8, description="points per resampled scan")
    resample_max_gap_deg: float = Field(
        20.0,
        gt=0,
        le=180,
        description="angular gaps wider than this (seen from the centre) stay empty",
    )
    min_points_per_scan: int = Field(
        8, ge=3, description="scans with fewer valid returns are skipped"
    )
    max_axis_tilt_deg: float = Field(
        75.0, gt=0, lt=90, description="axes steeper than this have no usable roll reference"
    )
    min_window_straightness: float = Field(
        0.6,
        ge=0,
        le=1,
        description=(
            "least ratio of the straight distance between the descriptor window's first "
            "and last scan centres to the travel between them: below it the window folds "
            "back on itself (the vehicle turned round in it, at a dead end), its middle "
            "is not the middle of the stretch binned and the stretch is binned twice"
        ),
    )
    spacing_m: float = Field(0.2, gt=0, description="travel between descriptors in the builder")

    @model_validator(mode="after")
    def _windows_nest(self) -> SlideImageConfig:
        if self.descriptor_window_m > self.axis_window_m:
            raise ValueError("descriptor_window_m must not exceed axis_window_m")
        return self

    @property
    def shape(self) -> tuple[int, int, int]:
        """Shape of the bins array: (radial, roll, along)."""
        return (self.radial_bins, self.roll_bins, self.along_bins)


class LibraryConfig(BaseModel):
    """How the descriptor library stores and answers."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    depth_gate_m: float | None = Field(
        3.5, gt=0, description="only references within this depth of the query are compared"
    )
    store_unstable: bool = Field(False, description="keep descriptors marked unstable")
    query_unstable: bool = Field(False, description="answer queries made with unstable descriptors")
    match_reversed: bool = Field(
        True, description="also compare the mirrored query (tunnel driven the other way)"
    )
