"""Umeyama alignment, ATE and RPE: hand-computed cases and parity with evo."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from memix.metrics import AlignmentError, Sim3, align_trajectory, ate, evaluate_poses, rpe, umeyama
from memix.metrics.trajectory_io import read_tum, write_tum


def _poses(rotations: np.ndarray, positions: np.ndarray) -> np.ndarray:
    out = np.tile(np.eye(4), (len(positions), 1, 1))
    out[:, :3, :3] = rotations
    out[:, :3, 3] = positions
    return out


def _random_trajectory(rng: np.random.Generator, n: int) -> np.ndarray:
    rots = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0)).as_matrix()
    pos = np.cumsum(rng.normal(0, 0.1, (n, 3)), axis=0)
    return _poses(rots, pos)


def test_umeyama_recovers_known_sim3_exactly() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(40, 3))
    r = Rotation.from_rotvec([0.3, -1.2, 0.7]).as_matrix()
    truth = Sim3(r, np.array([1.5, -2.0, 0.25]), 3.7)
    est = umeyama(x, truth.apply(x), with_scale=True)
    np.testing.assert_allclose(est.rotation, r, atol=1e-12)
    np.testing.assert_allclose(est.translation, truth.translation, atol=1e-12)
    assert est.scale == pytest.approx(3.7, abs=1e-12)
    # SE(3): scale stays 1 and a rigid motion is recovered exactly.
    rigid = Sim3(r, truth.translation, 1.0)
    est2 = umeyama(x, rigid.apply(x), with_scale=False)
    assert est2.scale == 1.0
    np.testing.assert_allclose(est2.rotation, r, atol=1e-12)
    # inverse composes to identity
    np.testing.assert_allclose(truth.inverse().apply(truth.apply(x)), x, atol=1e-12)


def test_umeyama_handles_reflection_and_degenerate_input() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(20, 3))
    y = x * np.array([1.0, 1.0, -1.0])  # a mirror image: the best *rotation* is returned
    assert np.linalg.det(umeyama(x, y).rotation) == pytest.approx(1.0)
    same = np.ones((5, 3))  # all points coincide: evo raises too
    with pytest.raises(AlignmentError, match="degenerate"):
        umeyama(same, same)
    with pytest.raises(AlignmentError, match=r"\[N, 3\]"):
        umeyama(x, y[:5])


def test_ate_hand_computed_square() -> None:
    # Ref: square corners in z = 0; estimate lifted by ±1 in z so that the optimal rotation is I,
    # t = 0 and s = trace(D)/σx² = 2 / 3. Errors: |(s − 1)a, (s − 1)b, ±s| → rmse² = 2/9 + 4/9.
    ref_xy = np.array([[1, 1], [-1, -1], [1, -1], [-1, 1]], dtype=float)
    ref = np.c_[ref_xy, np.zeros(4)]
    est = np.c_[ref_xy, np.array([1.0, 1.0, -1.0, -1.0])]
    ref_p = _poses(np.tile(np.eye(3), (4, 1, 1)), ref)
    est_p = _poses(np.tile(np.eye(3), (4, 1, 1)), est)
    assert ate(est_p, ref_p).rmse == pytest.approx(math.sqrt(6.0) / 3.0, abs=1e-14)
    assert ate(est_p, ref_p, with_scale=False).rmse == pytest.approx(1.0, abs=1e-14)
    assert ate(est_p, ref_p, align=False).rmse == pytest.approx(1.0, abs=1e-14)
    shifted = est_p.copy()
    shifted[:, :3, 3] = ref + np.array([0.3, 0.4, 0.0])
    stats = ate(shifted, ref_p, align=False)
    assert stats.rmse == pytest.approx(0.5) and stats.max == pytest.approx(0.5)
    assert ate(shifted, ref_p).rmse == pytest.approx(0.0, abs=1e-12)


def test_rpe_hand_computed() -> None:
    n = 6
    zigzag = np.c_[np.arange(n), np.arange(n) % 2, np.zeros(n)]  # |Δp| = √2 per frame
    ident = np.tile(np.eye(3), (n, 1, 1))
    ref = _poses(ident, zigzag)
    # Estimate with an extra 10° yaw per frame: every relative rotation error is 10°.
    yaw = Rotation.from_euler("z", np.arange(n)[:, None] * 10.0, degrees=True).as_matrix()
    _, r_stats = rpe(_poses(yaw, zigzag), ref, align=False)
    assert r_stats.rmse == pytest.approx(10.0, abs=1e-10)
    assert r_stats.count == n - 1
    # Relative rotations are untouched by the Sim(3) alignment.
    assert rpe(_poses(yaw, zigzag), ref)[1].rmse == pytest.approx(10.0, abs=1e-10)
    # Twice the motion, no rotation: E_i translates by 2Δp − Δp = Δp, |Δp| = √2.
    est_t = _poses(ident, 2.0 * zigzag)
    assert rpe(est_t, ref, align=False)[0].rmse == pytest.approx(math.sqrt(2.0), abs=1e-14)
    assert rpe(est_t, ref)[0].rmse == pytest.approx(0.0, abs=1e-12)  # the scale is corrected
    assert rpe(est_t, ref, delta=2, align=False)[0].rmse == pytest.approx(2.0, abs=1e-14)


def test_align_trajectory_and_errors() -> None:
    rng = np.random.default_rng(3)
    ref = _random_trajectory(rng, 30)
    s = Sim3(Rotation.from_rotvec([0.1, 0.2, -0.3]).as_matrix(), np.array([1.0, 2.0, 3.0]), 0.4)
    est = s.inverse().apply_poses(ref)
    aligned, fitted = align_trajectory(est, ref)
    np.testing.assert_allclose(aligned, ref, atol=1e-10)
    assert fitted.scale == pytest.approx(0.4, rel=1e-10)
    m = evaluate_poses(est, ref)
    assert m.ate == pytest.approx(0.0, abs=1e-10) and m.rpe_rot_deg == pytest.approx(0, abs=1e-6)
    assert m.scale == pytest.approx(0.4, rel=1e-10)
    bad = est.copy()
    bad[4, 0, 0] = np.nan
    with pytest.raises(AlignmentError, match="pose 4"):
        ate(bad, ref)
    with pytest.raises(AlignmentError, match="associate"):
        ate(est[:10], ref)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_ate_rpe_match_evo(seed: int) -> None:
    evo_main_ape = pytest.importorskip("evo.main_ape")
    from evo.core import metrics as evo_metrics
    from evo.core.trajectory import PoseTrajectory3D
    from evo.main_rpe import rpe as evo_rpe

    rng = np.random.default_rng(seed)
    n = 60
    ref = _random_trajectory(rng, n)
    world = Sim3(
        Rotation.from_rotvec(rng.normal(size=3)).as_matrix(), rng.normal(size=3) * 5, 0.2 + 3 * seed
    )
    est = world.apply_poses(ref)
    noise_r = Rotation.from_rotvec(rng.normal(0, 0.02, (n, 3))).as_matrix()
    est[:, :3, :3] = est[:, :3, :3] @ noise_r
    est[:, :3, 3] += rng.normal(0, 0.05, (n, 3))

    ts = np.arange(n, dtype=float)

    def traj(p: np.ndarray) -> PoseTrajectory3D:
        return PoseTrajectory3D(poses_se3=list(p), timestamps=ts)

    rel = evo_metrics.PoseRelation
    evo_ate = evo_main_ape.ape(
        traj(ref), traj(est), rel.translation_part, align=True, correct_scale=True
    ).stats["rmse"]
    kw = dict(delta=1, delta_unit=evo_metrics.Unit.frames, rel_delta_tol=0.01, all_pairs=True)
    evo_rpe_t = evo_rpe(
        traj(ref),
        copy.deepcopy(traj(est)),
        rel.translation_part,
        align=True,
        correct_scale=True,
        **kw,
    ).stats["rmse"]
    evo_rpe_r = evo_rpe(
        traj(ref), traj(est), rel.rotation_angle_deg, align=True, correct_scale=True, **kw
    ).stats["rmse"]
    evo_ate_se3 = evo_main_ape.ape(traj(ref), traj(est), rel.translation_part, align=True).stats
    ours = evaluate_poses(est, ref)
    assert abs(ours.ate - evo_ate) < 1e-9
    assert abs(ours.rpe_trans - evo_rpe_t) < 1e-9
    assert abs(ours.rpe_rot_deg - evo_rpe_r) < 1e-9
    ours_se3 = ate(est, ref, with_scale=False)
    for key in ("rmse", "mean", "median", "std", "min", "max", "sse"):
        assert abs(getattr(ours_se3, key) - evo_ate_se3[key]) < 1e-9, key


def test_tum_roundtrip_and_evo_reader(tmp_path) -> None:
    rng = np.random.default_rng(5)
    poses = _random_trajectory(rng, 12)
    path = tmp_path / "traj.txt"
    write_tum(path, poses, np.arange(12) * 0.5)
    ts, back = read_tum(path)
    np.testing.assert_allclose(ts, np.arange(12) * 0.5)
    np.testing.assert_allclose(back, poses, atol=1e-12)
    assert not list(tmp_path.glob("*.tmp"))
    file_interface = pytest.importorskip("evo.tools.file_interface")
    evo_traj = file_interface.read_tum_trajectory_file(str(path))
    np.testing.assert_allclose(np.array(evo_traj.poses_se3), poses, atol=1e-12)
    bad = tmp_path / "bad.txt"
    bad.write_text("0 1 2 3\n")
    with pytest.raises(ValueError, match=r"bad\.txt:1"):
        read_tum(bad)


@given(
    rotvec=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    shift=st.lists(st.floats(-100.0, 100.0), min_size=3, max_size=3),
    scale=st.floats(1e-2, 1e2),
    seed=st.integers(0, 2**16),
)
@settings(max_examples=60, deadline=None)
def test_umeyama_property_exact_recovery(rotvec, shift, scale, seed) -> None:
    x = np.random.default_rng(seed).normal(size=(12, 3))
    truth = Sim3(Rotation.from_rotvec(rotvec).as_matrix(), np.array(shift), scale)
    est = umeyama(x, truth.apply(x))
    np.testing.assert_allclose(est.apply(x), truth.apply(x), atol=1e-8 * max(1.0, scale, 100.0))
    assert est.scale == pytest.approx(scale, rel=1e-9)
    assert np.linalg.det(est.rotation) == pytest.approx(1.0)


def test_non_rigid_poses_are_refused_naming_the_pose() -> None:
    rng = np.random.default_rng(7)
    ref = _random_trajectory(rng, 6)
    scaled = ref.copy()
    scaled[2, :3, :3] *= 1.5  # a scale folded into the rotation block
    with pytest.raises(AlignmentError, match=r"^est_poses: pose 2 is not a rigid camera-to-world"):
        evaluate_poses(scaled, ref)
    mirrored = ref.copy()
    mirrored[3, :3, 0] *= -1.0  # det −1: a reflection, not a rotation
    with pytest.raises(AlignmentError, match=r"^ref_poses: pose 3 is not a rigid"):
        ate(ref, mirrored)
    projective = ref.copy()
    projective[0, 3, :] = [0.0, 0.0, 0.1, 1.0]
    with pytest.raises(AlignmentError, match="its last row 0 0 0 1"):
        rpe(projective, ref)
    f32 = ref.astype(np.float32).astype(np.float64)  # float32 round-off is accepted
    assert evaluate_poses(f32, ref).ate == pytest.approx(0.0, abs=1e-5)


@pytest.mark.parametrize(
    ("line", "fragment"),
    [
        ("0 1 2 3 0 0 0 x", "bad.txt:2: expected 8 numbers 'timestamp tx ty tz qx qy qz qw', got"),
        ("0 1 2 nan 0 0 0 1", "bad.txt:2: non-finite value in '0 1 2 nan 0 0 0 1'"),
        ("0 1 2 3 0 0 0 0", "bad.txt:2: the quaternion qx qy qz qw has norm 0; a rotation needs"),
        ("0 1 2 3 0 0 0 1.05", "bad.txt:2: the quaternion qx qy qz qw has norm 1.05; a rotation"),
    ],
)
def test_tum_reader_names_the_bad_line(tmp_path, line, fragment) -> None:
    from memix.errors import MemixError

    bad = tmp_path / "bad.txt"
    bad.write_text(f"# timestamp tx ty tz qx qy qz qw\n{line}\n")
    with pytest.raises(MemixError) as exc:
        read_tum(bad)
    assert isinstance(exc.value, ValueError) and fragment in str(exc.value)


def test_tum_reader_takes_rounded_quaternions_as_evo_does(tmp_path) -> None:
    """A trajectory written with 3 decimals has quaternion norms off by up to 1e-3 (this one
    1.0015): it is read, normalised, to the same poses evo reads."""
    path = tmp_path / "rounded.txt"
    path.write_text("0 1 2 3 0.5 0.5 0.5 0.503\n1 1 2 3 0.0 0.0 0.0 0.999\n")
    _, poses = read_tum(path)
    q = np.array([0.5, 0.5, 0.5, 0.503])
    np.testing.assert_allclose(poses[0, :3, :3], Rotation.from_quat(q).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(poses[1, :3, :3], np.eye(3), atol=1e-15)
    file_interface = pytest.importorskip("evo.tools.file_interface")
    evo_traj = file_interface.read_tum_trajectory_file(str(path))
    np.testing.assert_allclose(np.array(evo_traj.poses_se3), poses, atol=1e-12)


def test_degenerate_trajectories_are_refused_naming_the_trajectory() -> None:
    """evo refuses these too; the message says which trajectory and why, not only 'umeyama'."""
    rng = np.random.default_rng(11)
    ref = _random_trajectory(rng, 8)
    with pytest.raises(AlignmentError) as exc:  # two positions always lie on one line
        evaluate_poses(ref[:2], ref[:2])
    assert str(exc.value) == (
        "Sim(3) alignment needs at least 3 poses whose positions are not on one line, got 2 "
        "(evo refuses too)"
    )
    static = np.tile(ref[:1], (8, 1, 1))
    with pytest.raises(AlignmentError) as exc:
        ate(ref, static)
    assert str(exc.value).startswith(
        "ref_poses: the 8 camera positions coincide (a static camera): no Sim(3) alignment"
    )
    line = ref.copy()
    line[:, :3, 3] = np.outer(np.arange(8.0), [0.3, -0.1, 2.0]) + 1.0
    with pytest.raises(AlignmentError, match=r"^est_poses: the 8 camera positions lie on one "):
        rpe(line, ref)
    with pytest.raises(AlignmentError, match=r"^est_poses: .*no SE\(3\) alignment"):
        ate(line, ref, with_scale=False)
    with pytest.raises(AlignmentError, match="hold no poses"):
        ate(np.zeros((0, 4, 4)), np.zeros((0, 4, 4)), align=False)
    assert ate(ref[:1], ref[:1], align=False).rmse == 0.0  # no alignment: one pose is enough
    with pytest.raises(AlignmentError, match="at least 3 points"):
        umeyama(np.eye(3)[:2], np.eye(3)[:2])


@pytest.mark.parametrize("delta", [1.5, True, "1"])
def test_rpe_delta_must_be_an_integer(delta) -> None:
    ref = _random_trajectory(np.random.default_rng(12), 6)
    with pytest.raises(ValueError, match="delta must be an integer number of frames"):
        rpe(ref, ref, delta=delta)  # type: ignore[arg-type]
    assert rpe(ref, ref, delta=np.int64(2))[0].count == 4
