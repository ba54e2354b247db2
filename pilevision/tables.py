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
#: where the wedge is the model, or where the tail model did not fit: flag ``model_misfit``).
FRAME_COLUMNS = (
    "source", "frame", "time_s", "status", "error", "flags", "flag_codes",
    "h_m_cm", "x_peak_cm", "x_p_fit_cm", "direction", "angle_deg", "angle_err_deg",
    "wedge_angle_deg", "wedge_angle_err_deg",
    "tail_length_cm", "tail_length_err_cm", "a_cm", "v_cm_s", "v_err_cm_s", "gamma_per_s",
    "H_cm", "u_cm_s", "u_over_v", "rms_residual_cm", "n_points", "has_tail", "px_per_cm",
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
