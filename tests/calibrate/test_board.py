"""Calibration from a printed chessboard in the cell plane (pilevision.calibrate.board)."""

import json
import math

import numpy as np
import pytest

from pilevision.calibrate import Calibration, from_corners
from pilevision.calibrate.board import BoardSpecError, from_board, parse_board_spec
from pilevision.errors import CalibrationError
from pilevision.synth.board import Board, render_board

BOARD = Board(cols=9, rows=6, square_cm=3.0, origin_cm=(6.0, 3.0))
SPEC = "chessboard:9x6:3"


@pytest.fixture(scope="module", params=[0.0, 0.04], ids=["pinhole", "k1=0.04"])
def fitted(request):
    """A 960x540 render of the board (through a lens with radial distortion k1) and the
    calibration from it."""
    r = render_board(BOARD, k1=request.param, seed=1)
    return r, from_board(r.image, SPEC, origin_cm=BOARD.origin_cm, source="board.png")


def test_the_true_corners_reproject_within_a_third_of_a_pixel(fitted):
    r, cal = fitted
    u, v = cal.cm_to_px(r.corners_cm[:, 0], r.corners_cm[:, 1])
    err = np.hypot(u - r.corners_px[:, 0], v - r.corners_px[:, 1])
    assert err.max() < 0.3
    assert cal.residual_px < 0.3
    assert cal.method == "board" and cal.image_size == (960, 540)


def test_lengths_in_the_cell_plane_within_a_thousandth(fitted):
    r, cal = fitted
    x, h = cal.px_to_cm(r.corners_px[:, 0], r.corners_px[:, 1])
    for a, b in ((0, -1), (BOARD.cols - 1, -BOARD.cols)):      # the two diagonals
        true = math.hypot(*(r.corners_cm[b] - r.corners_cm[a]))
        got = math.hypot(x[b] - x[a], h[b] - h[a])
        assert abs(got / true - 1) < 1e-3
    # the frame: origin_cm puts the board's first inner corner there, x right, h up
    assert abs(x[0] - BOARD.origin_cm[0]) < 0.02 and abs(h[0] - BOARD.origin_cm[1]) < 0.02
    assert x[BOARD.cols - 1] > x[0] and h[-1] > h[0]


def test_the_lens_is_kept_through_json_and_maps_both_ways(fitted):
    r, cal = fitted
    back = Calibration.from_json(cal.to_json())
    u, v = r.corners_px[:, 0], r.corners_px[:, 1]
    np.testing.assert_array_equal(np.array(back.px_to_cm(u, v)), np.array(cal.px_to_cm(u, v)))
    np.testing.assert_array_equal(back.dist_coeffs, cal.dist_coeffs)
    x, h = cal.px_to_cm(u, v)
    uu, vv = cal.cm_to_px(x, h)
    assert np.max(np.hypot(uu - u, vv - v)) < 1e-9
    assert 0 < cal.uncertainty_cm < 0.2
    assert cal.corners_image_px.shape == (4, 2) and cal.outline_image_px.shape == (256, 2)


def test_a_calibration_without_the_lens_writes_what_it_wrote():
    cal = from_corners([[100, 50], [900, 60], [880, 480], [110, 470]], image_size=(960, 540))
    d = cal.to_dict()
    assert "camera_matrix" not in d and "dist_coeffs" not in d
    assert Calibration.from_dict(json.loads(json.dumps(d))).to_dict() == d


def test_the_lens_needs_both_parts_and_no_k1():
    c = [[100, 50], [900, 60], [880, 480], [110, 470]]
    K = [[550.0, 0, 479.5], [0, 550.0, 269.5], [0, 0, 1]]
    with pytest.raises(ValueError, match="go together"):
        Calibration(c, camera_matrix=K, image_size=(960, 540))
    with pytest.raises(ValueError, match="k1 must be 0"):
        Calibration(c, camera_matrix=K, dist_coeffs=[0.01, 0], k1=0.01, image_size=(960, 540))


def test_board_specs_parse():
    s = parse_board_spec(" chessboard:9x6:2.5 ")
    assert (s.cols, s.rows, s.square_cm) == (9, 6, 2.5)
    assert parse_board_spec("chessboard:7X5:3cm").square_cm == 3.0


@pytest.mark.parametrize("spec, what", [
    ("9x6:2.5", "expected chessboard:COLSxROWS:SQUARE_CM"),
    ("chessboard:9x6", "expected chessboard:COLSxROWS:SQUARE_CM"),
    ("circles:9x6:2.5", "expected chessboard"),
    ("chessboard:2x6:2.5", "at least 3x3"),
    ("chessboard:9x6:0", "positive number of cm"),
    ("chessboard:9x6:1e999", "positive number of cm"),
])
def test_a_bad_spec_names_the_option_in_one_line(spec, what):
    img = np.zeros((100, 100), np.uint8)
    with pytest.raises(BoardSpecError) as exc:
        from_board(img, spec)
    msg = str(exc.value)
    assert msg.startswith("--board") and what in msg and "\n" not in msg
    assert isinstance(exc.value, ValueError) and isinstance(exc.value, CalibrationError)


def test_no_board_in_the_image_says_so_in_one_line():
    img = np.random.default_rng(0).integers(100, 140, (180, 320), dtype=np.uint8)
    with pytest.raises(CalibrationError) as exc:
        from_board(img, SPEC, source="empty.png")
    msg = str(exc.value)
    assert msg.startswith("--board chessboard:9x6") and "empty.png" in msg and "\n" not in msg


def test_calibrate_command_takes_a_board_and_refuses_a_bad_spec(tmp_path, capsys):
    """``pilevision calibrate BOARD.png --board ...`` writes a calibration whose board-plane
    lengths are right; a spec that does not parse is a usage error naming --board."""
    import json

    import cv2

    from pilevision.calibrate import Calibration
    from pilevision.cli import main
    from pilevision.synth.board import Board, render_board

    board = Board(cols=9, rows=6, square_cm=3.0, origin_cm=(6.0, 3.0))
    r = render_board(board, k1=0.0, seed=3)
    img = tmp_path / "board.png"
    cv2.imwrite(str(img), r.image if r.image.ndim == 2 else r.image[..., ::-1])
    out = tmp_path / "cal.json"
    assert main(["calibrate", str(img), "--board", "chessboard:9x6:3", "--board-origin",
                 "6,3", "--out", str(out), "-q"]) == 0
    cal = Calibration.from_dict(json.loads(out.read_text()))
    (x0, x1), (h0, h1) = cal.px_to_cm(r.corners_px[[0, -1], 0], r.corners_px[[0, -1], 1])
    span = np.hypot(x1 - x0, h1 - h0)
    true = np.hypot(*(r.corners_cm[-1] - r.corners_cm[0]))
    assert abs(span / true - 1) < 1e-3
    assert main(["calibrate", str(img), "--board", "chessboard:9:3", "--out",
                 str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) >= 1 and "--board" in err[-1]
    assert not (tmp_path / "x.json").exists()
