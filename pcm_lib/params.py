"""Every number the model uses, in one readable, validated place.

The paper fixes a few (Table 2: q_n, 1/c, kappa; the emotion exponent n; the
inference gains alpha, lambda); everything else it leaves open.  Each open choice
is a field here with the default documented in ``docs/model.md``.  A scenario
file may override any field; nothing in the code reads a constant from
elsewhere.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field


class ModelParams(BaseModel):
    """Parameters of the PCM shared by every agent of a run."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    # --- scale and chart (Model > FoC; Appendix A) --------------------------------
    unit_m: float = Field(
        0.044, gt=0, description="length of one model unit in metres (the cube's edge; feasibility choice: docs/model.md)"
    )
    depth_of_field: float = Field(10.0, gt=0, description="1/c in model units (Table 2)")
    eye_height_m: float = Field(0.045, ge=0, description="height of a viewer's eye above the floor")

    # --- bounded field of view (Appendix 'Perceived value': v_tot) ----------------
    fov_h_deg: float = Field(90.0, gt=0, lt=180, description="horizontal field of view (feasibility choice: docs/model.md)")
    fov_v_deg: float = Field(60.0, gt=0, lt=180, description="vertical field of view (feasibility choice: docs/model.md)")
    far_units: float = Field(23.0, gt=0, description="far bound of the represented field, in units (the arena: docs/model.md)")
    reference_volume_units3: float | None = Field(
        None, gt=0, description="v_tot of mu, in units^3; None: the chart volume of the bounded field"
    )

    # --- appraisal (Model > Uncertainty; Appendix 'Attentional focalisation') -----
    q_n: float = Field(0.5, gt=0, lt=1, description="neutral preference (Table 2)")
    attention_width_units: float = Field(3.0, gt=0, description="sigma of gamma, in chart units (feasibility choice: docs/model.md)")
    kappa: float = Field(20.0, ge=0, description="acuity constant of zeta (Table 2)")
    eccentricity_scale: float = Field(
        1.0 / math.pi, gt=0, description="eps = (floor-plane bearing in radians) * scale"
    )
    omega_unit_m: float | None = Field(
        None, gt=0, description="unit of the distance omega in rho = 2 zeta / omega, in metres; None: unit_m"
    )
    mu0: float = Field(1.0, ge=0, le=1, description="mean of the ideal state P")
    sigma0: float = Field(0.01, gt=0, le=1, description="variance of the ideal state P")
    variance_floor: float = Field(1e-3, gt=0, description="smallest variance given to Q")

    # --- emotion (Appendix 'Action 1') --------------------------------------------
    emotion_exponent: float = Field(7.0, gt=0, description="n of the l^n means (paper: 7)")

    # --- inference (Appendix 'Inverse inference on preferences') ------------------
    gain_alpha: float = Field(1.0, description="alpha of g(v, q)")
    gain_lambda: float = Field(25.0, description="lambda of g(v, q)")
    gain_power: float = Field(3.0, gt=0, description="f(x) = x^power (odd; paper: 3)")

    # --- moves (Appendix 'Simplest case'; Algorithm notes on 'blurring') ----------
    step_m: float = Field(0.06, ge=0, description="length of one forward step in the world")
    turn_deg: float = Field(40.0, ge=0, description="angle of one turn (calibrated: docs/situations.md)")
    allow_backward: bool = Field(False, description="add a backward step to the move set")
    imagined_step_scale: float = Field(
        1.0, gt=0, description="speed in imagination / in the world at the first imagined step (the text's: "
        "an executed move lands where it was imagined)"
    )
    imagined_step_growth: float = Field(
        0.0, ge=0, description="added to that ratio at each deeper imagined step (planning.imagined_step_lengths)"
    )
    imagined_collisions: bool = Field(True, description="a subject imagines its blocked moves as blocked")

    # --- planning (eq. FE; Algorithm 6) -------------------------------------------
    tie_tolerance: float = Field(1e-9, ge=0, description="FEs within this of the minimum are ties")

    @property
    def c(self) -> float:
        """c of the chart matrix, per model unit."""
        return 1.0 / self.depth_of_field

    @property
    def omega_unit(self) -> float:
        """Metres per unit of omega."""
        return self.unit_m if self.omega_unit_m is None else self.omega_unit_m

    @property
    def half_fov_h(self) -> float:
        return math.radians(self.fov_h_deg) / 2.0

    @property
    def half_fov_v(self) -> float:
        return math.radians(self.fov_v_deg) / 2.0
