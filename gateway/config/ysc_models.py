"""Configuration of the generic yaw stability controller (the ``[ysc]`` section).

The vehicle and design sections are the inputs of the gain table that
``asr-gateway ysc-gains`` computes (paper section 4.2, eq. (25)); the table carries a
hash of them, and the gateway refuses a table whose hash does not match its own
configuration. The defaults describe the project's Doblò-class van, the vehicle the
simulation models (``gateway.sim.params``); a test holds the two equal.
"""

from __future__ import annotations

from typing import Annotated, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from gateway.config.errors import FieldCheckError

Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)


class YscVehicleConfig(_Frozen):
    """The vehicle as the single-track design model (1) and eqs. (21)-(27) see it."""

    mass_kg: Annotated[float, Field(gt=100.0, le=40_000.0)] = Field(
        1800.0, description="vehicle mass as driven (the simulation's 'as tested' mass)")
    yaw_inertia_kg_m2: Annotated[float, Field(gt=10.0, le=500_000.0)] = Field(
        3200.0, description="yaw moment of inertia I_z about the centre of gravity")
    cg_to_front_axle_m: Annotated[float, Field(gt=0.1, le=10.0)] = Field(
        1.239, description="l_f: centre of gravity to the front axle")
    cg_to_rear_axle_m: Annotated[float, Field(gt=0.1, le=10.0)] = Field(
        1.516, description="l_r: centre of gravity to the rear axle")
    cornering_stiffness_front_n_per_rad: Annotated[float, Field(gt=1000.0, le=1e6)] = Field(
        60_000.0, description="C_fo, PER TYRE (the axle has twice this), at nominal load")
    cornering_stiffness_rear_n_per_rad: Annotated[float, Field(gt=1000.0, le=1e6)] = Field(
        85_000.0, description="C_ro, PER TYRE (the axle has twice this), at nominal load")
    track_front_m: Annotated[float, Field(gt=0.5, le=3.0)] = Field(
        1.52, description="l_w1 of (26): front track width")
    track_rear_m: Annotated[float, Field(gt=0.5, le=3.0)] = Field(
        1.52, description="l_w2 of (27): rear track width")
    wheel_radius_m: Annotated[float, Field(gt=0.1, le=1.0)] = Field(
        0.31, description="R_w of (26)/(27): effective rolling radius")
    cg_height_m: Annotated[float, Field(gt=0.1, le=3.0)] = Field(
        0.62, description="centre of gravity height, for the wheel loads that bound each "
        "wheel's brake torque at mu F_z R_w")
    steering_ratio: Annotated[float, Field(gt=1.0, le=40.0)] = Field(
        16.0, description="steering wheel angle per road-wheel angle (ESP_Steering carries "
        "the steering wheel angle)")


class YscDesignConfig(_Frozen):
    """LQR design of the gain table (eq. (25)), scheduled with speed."""

    speed_min_mps: Annotated[float, Field(gt=0.5, le=20.0)] = Field(
        5.0, description="lowest speed of the gain table; below it the table's first row")
    speed_max_mps: Annotated[float, Field(gt=5.0, le=80.0)] = Field(
        45.0, description="highest speed of the gain table (162 km/h); above it the last row")
    speed_step_mps: Annotated[float, Field(gt=0.1, le=10.0)] = Field(
        2.5, description="spacing of the table's speeds; the gains are interpolated between")
    side_slip_error_max_rad: Positive = Field(
        0.035, description="Bryson weight of the LQR: the side slip error (2 deg) that "
        "costs as much as the largest yaw moment")
    yaw_rate_error_max_radps: Positive = Field(
        0.05, description="Bryson weight of the LQR: the yaw rate error (about 3 deg/s) that "
        "costs as much as the largest yaw moment")
    yaw_moment_max_nm: Positive = Field(
        6000.0, description="Bryson weight of the LQR: the largest corrective yaw moment, "
        "about what one braked front wheel gives at mu = 1")

    @model_validator(mode="after")
    def _speeds_ordered(self) -> Self:
        if self.speed_max_mps <= self.speed_min_mps:
            raise FieldCheckError("speed_max_mps", self.speed_max_mps,
                                  f"must be above speed_min_mps ({self.speed_min_mps:g})")
        return self


class YscEstimatorConfig(_Frozen):
    """Noise of the Kalman side-slip estimator on the single-track model (1).

    The filter and the reasons for these values: :mod:`gateway.core.ysc.kalman`.
    """

    min_speed_mps: Annotated[float, Field(gt=0.5, le=10.0)] = Field(
        2.0, description="below it the filter holds beta = 0 and restarts its covariance: "
        "the model's A grows as 1/V^2 and its linear tyre means nothing at parking speeds; "
        "below the activation speed, so the filter has settled when the controller may act")
    yaw_rate_noise_rms_radps: Annotated[float, Field(gt=0.0, le=0.5)] = Field(
        0.0087, description="R of the yaw-rate measurement: 0.5 deg/s rms, the upper end of "
        "a production ESP yaw-rate sensor's noise (0.3-0.5 deg/s)")
    lat_accel_noise_rms_mps2: Annotated[float, Field(gt=0.0, le=5.0)] = Field(
        0.4, description="R of the lateral acceleration: 0.2 m/s^2 sensor noise and about "
        "0.35 m/s^2 from road bank and body roll (2 deg of tilt), added in quadrature")
    side_slip_process_noise_rad_per_sqrt_s: Annotated[float, Field(gt=0.0, le=5.0)] = Field(
        0.05, description="Q of beta' as white-noise intensity: a linear-tyre force error of "
        "1 m/s^2 rms near the limit, correlated over 0.5 s, seen at 20 m/s")
    yaw_rate_process_noise_radps_per_sqrt_s: Annotated[float, Field(gt=0.0, le=20.0)] = Field(
        0.38, description="Q of r' as white-noise intensity: the same tyre force error on the "
        "front axle (about 1200 Nm of yaw moment over I_z), correlated over 0.5 s")
    initial_side_slip_std_rad: Annotated[float, Field(gt=0.0, le=0.5)] = Field(
        0.05, description="P of beta when the filter starts: 3 deg, a hard cornering side "
        "slip, so the first measurements are trusted over the zero it starts from")


class YscActivationConfig(_Frozen):
    """When the generic YSC intervenes, and how far it cuts the motor torque."""

    min_speed_mps: Annotated[float, Field(gt=1.0, le=30.0)] = Field(
        5.0, description="no intervention starts below 18 km/h: the steady-state references "
        "(21)/(23) and the filter's linear tyre are poor at manoeuvring speeds, and a skid "
        "there carries little energy")
    exit_speed_mps: Annotated[float, Field(gt=0.5, le=30.0)] = Field(
        3.0, description="an intervention in progress ends at once below it; 2 m/s under "
        "min_speed_mps so a car slowing through that speed does not toggle the brake")
    yaw_rate_error_on_radps: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        0.035, description="|r_nom - r| that starts an intervention (2 deg/s): four times "
        "the gyro's noise (0.5 deg/s rms), so noise alone never brakes; low enough that the "
        "ISO 3888-1 lane change at 80 km/h (0.63 g) is corrected while the yaw rate lags the "
        "reference (at 4 deg/s the tracking error fell 36 %, at 2 deg/s 59 %, "
        "docs/ysc.md)")
    yaw_rate_error_off_radps: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        0.0175, description="|r_nom - r| below which an intervention may end (1 deg/s): half "
        "the start threshold, so the error hovering near it does not chatter")
    side_slip_on_fraction_of_limit: Annotated[float, Field(gt=0.0, le=2.0)] = Field(
        0.5, description="|beta estimate| that starts an intervention, as a fraction of "
        "beta_limit (24): half of 11 deg on a dry road, far above a linear-range side slip "
        "(below 1 deg at 0.4 g) and a slide the yaw rate alone may not show")
    side_slip_off_fraction_of_limit: Annotated[float, Field(gt=0.0, le=2.0)] = Field(
        0.3, description="|beta estimate| below which an intervention may end, as a fraction "
        "of beta_limit (24)")
    off_hold_s: Annotated[float, Field(ge=0.0, le=5.0)] = Field(
        0.3, description="both errors must stay below their off thresholds this long before "
        "the intervention ends: about one yaw oscillation period of a van at speed, so a "
        "skid that swings through zero error is not let go mid-swing")
    yaw_rate_error_full_cut_radps: Annotated[float, Field(gt=0.0, le=2.0)] = Field(
        0.2, description="|r_nom - r| at which the motor torque ceiling reaches 0 (11 deg/s, "
        "a clear spin or plough); between the on threshold and this the ceiling falls "
        "linearly from the driver torque")
    side_slip_full_cut_fraction_of_limit: Annotated[float, Field(gt=0.0, le=3.0)] = Field(
        1.0, description="|beta estimate| at which the motor torque ceiling reaches 0, as a "
        "fraction of beta_limit (24): at the side slip limit no drive torque is left to "
        "use up the tyres' grip")

    @model_validator(mode="after")
    def _thresholds_ordered(self) -> Self:
        if self.exit_speed_mps >= self.min_speed_mps:
            raise FieldCheckError("exit_speed_mps", self.exit_speed_mps,
                                  f"must be below min_speed_mps ({self.min_speed_mps:g})")
        if self.yaw_rate_error_off_radps >= self.yaw_rate_error_on_radps:
            raise FieldCheckError("yaw_rate_error_off_radps", self.yaw_rate_error_off_radps,
                                  "must be below yaw_rate_error_on_radps "
                                  f"({self.yaw_rate_error_on_radps:g}): the hysteresis")
        if self.yaw_rate_error_full_cut_radps <= self.yaw_rate_error_on_radps:
            raise FieldCheckError("yaw_rate_error_full_cut_radps",
                                  self.yaw_rate_error_full_cut_radps,
                                  "must be above yaw_rate_error_on_radps "
                                  f"({self.yaw_rate_error_on_radps:g})")
        if self.side_slip_off_fraction_of_limit >= self.side_slip_on_fraction_of_limit:
            raise FieldCheckError("side_slip_off_fraction_of_limit",
                                  self.side_slip_off_fraction_of_limit,
                                  "must be below side_slip_on_fraction_of_limit "
                                  f"({self.side_slip_on_fraction_of_limit:g}): the hysteresis")
        if self.side_slip_full_cut_fraction_of_limit <= self.side_slip_on_fraction_of_limit:
            raise FieldCheckError("side_slip_full_cut_fraction_of_limit",
                                  self.side_slip_full_cut_fraction_of_limit,
                                  "must be above side_slip_on_fraction_of_limit "
                                  f"({self.side_slip_on_fraction_of_limit:g})")
        return self


class YscConfig(_Frozen):
    """Who controls yaw: the production ESP (``esp``) or the gateway itself (``generic``)."""

    mode: Literal["esp", "generic"] = Field(
        "esp", description="esp = the production ESP's own yaw control, which acts through "
        "its ASR torque requests and its brakes (paper section 4.1); generic = the gateway "
        "runs the generic YSC of section 4.2 on the ESP's sensor frames, reduces the motor "
        "torque itself and sends per-wheel brake torques in GW_BrakeRequest")
    gain_table_file: str = Field(
        "", description="the gain table written by `asr-gateway ysc-gains`; required "
        "with mode = generic (empty: none), and its parameter hash must match this configuration")
    road_friction: Annotated[float, Field(gt=0.05, le=1.5)] = Field(
        1.0, description="tyre-road friction mu assumed by (22), (24) and the brake torque "
        "bound mu F_z R_w; the ESP frames carry no friction estimate, so dry road")
    vehicle: YscVehicleConfig = Field(default_factory=YscVehicleConfig,
                                      description="the vehicle of the design model")
    design: YscDesignConfig = Field(default_factory=YscDesignConfig,
                                    description="the LQR design of the gain table")
    activation: YscActivationConfig = Field(
        default_factory=YscActivationConfig,
        description="when the generic YSC intervenes and how far it cuts the motor torque")
    estimator: YscEstimatorConfig = Field(
        default_factory=YscEstimatorConfig,
        description="noise of the Kalman side-slip estimator")

    @model_validator(mode="after")
    def _generic_needs_gains(self) -> Self:
        if self.mode == "generic" and not self.gain_table_file:
            raise FieldCheckError("gain_table_file", self.gain_table_file,
                                  "mode = generic needs the gain table "
                                  "(write one with `asr-gateway ysc-gains --config FILE`)")
        return self

    @model_validator(mode="after")
    def _filter_runs_where_the_controller_acts(self) -> Self:
        if self.estimator.min_speed_mps > self.activation.min_speed_mps:
            raise FieldCheckError("estimator.min_speed_mps", self.estimator.min_speed_mps,
                                  "must not be above activation.min_speed_mps "
                                  f"({self.activation.min_speed_mps:g}): the controller "
                                  "would act on a side slip the filter holds at 0")
        return self
