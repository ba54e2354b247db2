"""Column sets of the tables pilevision writes (one place, so every writer agrees).

Units are in the column names. A row exists for every frame, whatever happened to it:
failed frames carry NaN values, ``status`` and ``error``.
"""

#: ``frames.csv``: one row per frame (``FrameResult.to_row()`` plus source/frame/time;
#: ``u_cm_s`` and ``u_over_v`` are filled across frames by ``pilevision.growth.analysis``).
#: ``x_peak_cm`` is the measured peak, ``x_p_fit_cm`` the fitted curve's offset,
#: ``direction`` the side its flank runs to (+1: towards larger x; the away flank's for a
#: both-flank fit), which the front velocity follows;
#: ``gamma_per_s`` the gamma v = a gamma was computed with (v scales with it); ``flags`` the
#: frame's warnings from every stage, joined by " | " (empty when none), ``flag_codes`` their
#: codes (:mod:`pilevision.flags`), joined by spaces; ``wedge_angle_deg`` the straight
#: wedge's angle on the same flank, beside the tail model's ``angle_deg`` (the two are one
#: where the wedge is the model, or where the tail model did not fit: flag ``model_misfit``);
#: ``h_m_err_cm`` and ``H_err_cm`` the 1-sigma of h_m and H from the calibration (the
#: corners' errors, inferred corners' included), a measured outlet's own error and the
#: apex's own, read off the surface (``Profile.h_m_err_cm``).
FRAME_COLUMNS = (
    "source", "frame", "time_s", "status", "error", "flags", "flag_codes",
    "h_m_cm", "h_m_err_cm", "x_peak_cm", "x_p_fit_cm", "direction", "angle_deg",
    "angle_err_deg", "wedge_angle_deg", "wedge_angle_err_deg",
    "tail_length_cm", "tail_length_err_cm", "a_cm", "v_cm_s", "v_err_cm_s", "gamma_per_s",
    "H_cm", "H_err_cm", "u_cm_s", "u_over_v", "rms_residual_cm", "n_points", "has_tail",
    "px_per_cm",
    *("area_cm2", "area_err_cm2", "Q_cm2_s", "Q_err_cm2_s", "mass_rate_g_s",
      "mass_rate_err_g_s", "u_err_cm_s", "R_m_cm", "R_m_err_cm", "R_m_reason"),
)

#: the columns of ``FRAME_COLUMNS`` filled across frames by ``pilevision.growth.rates``
#: (NaN in the batch's rows): the area of the profile above the floor and its pour rate
#: Q = dA/dt (times the gap and the bulk density, the mass flow), u's error and the rolling
#: layer's thickness R_m = h_m u / (v - u) (``R_m_reason``: why it is NaN, empty otherwise)
RATE_COLUMNS = ("area_cm2", "area_err_cm2", "Q_cm2_s", "Q_err_cm2_s", "mass_rate_g_s",
                "mass_rate_err_g_s", "u_err_cm_s", "R_m_cm", "R_m_err_cm", "R_m_reason")

#: ``avalanches.csv``: one row per avalanche found across frames
#: (``pilevision.growth.avalanches``); ``edges``: "ok", or which edge of the event lies
#: between frames too far apart to bound it (``start``, ``end``, ``both``)
AVALANCHE_COLUMNS = (
    "source", "event_id", "start_frame", "end_frame", "start_time_s", "end_time_s",
    "duration_s", "angle_before_deg", "angle_before_err_deg", "angle_after_deg",
    "angle_after_err_deg", "drop_deg", "drop_err_deg", "area_moved_cm2",
    "area_moved_err_cm2", "front_advance_cm", "waiting_time_s", "edges",
)

#: joins a frame's flags in its ``flags`` column (no flag contains it)
FLAG_SEPARATOR = " | "

#: ``v_vs_H.csv``: the table behind the paper's Fig. 3b (``source`` tells apart the frames of
#: several inputs in one run).
V_VS_H_COLUMNS = ("source", "frame", "time_s", "H_cm", "v_cm_s", "v_err_cm_s", "gamma_per_s",
                  "half_v2_cm2_s2")

#: ``profiles.csv``: decimated surface profiles per frame (long format), for figures.
PROFILE_COLUMNS = ("source", "frame", "x_cm", "h_cm", "h_fit_cm")

#: ``profiles.parquet/`` (the default; ``pilevision.batch.profile_store``): the same
#: profiles as Parquet parts, with these columns and types (x_cm, h_cm and h_fit_cm as
#: float32: steps of 4e-6 cm at 45 cm, far below a pixel; NaN where not measured or not
#: fitted). Read it with :func:`pilevision.batch.read_profiles` (only the frames asked
#: for) or ``pandas.read_parquet``.
PROFILE_STORE_COLUMNS = PROFILE_COLUMNS
PROFILE_STORE_TYPES = {"source": "string", "frame": "int64", "x_cm": "float32",
                       "h_cm": "float32", "h_fit_cm": "float32"}

#: values of the ``status`` column
STATUS_OK = "ok"                # fitted
STATUS_FAILED = "failed"        # decode, calibration, segmentation or fit failed; see error
