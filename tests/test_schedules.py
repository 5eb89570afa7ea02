"""Schedules: threestudio's [start_step, start, end, end_step] ramps and the two-stage curriculum."""
import pytest

from artdeco_lite.schedules import OFFICIAL_STAGE1, OFFICIAL_STAGE2, CurriculumSchedules, Ramp
S1, S2 = OFFICIAL_STAGE1, OFFICIAL_STAGE2


def test_ramp_endpoints_midpoint_and_clamping():
    r = Ramp(100, 1.0, 3.0, 300)
    assert r(100) == 1.0 and r(300) == 3.0 and r(200) == pytest.approx(2.0)
    assert r(-50) == 1.0 and r(0) == 1.0  # clamped before start_step
    assert r(10_000) == 3.0  # clamped after end_step
    assert r(150) == pytest.approx(1.5)


def test_constant_and_step_function():
    c = Ramp.constant(7.0)
    assert [c(s) for s in (-1, 0, 5, 1e6)] == [7.0] * 4
    step = Ramp(10, 0.0, 1.0, 10)
    assert step(9) == 0.0 and step(10) == 1.0


def test_official_values():
    assert S1["t_min"](0) == 0.98 and S1["t_min"](8000) == 0.02 and S1["t_min"](15000) == 0.02
    assert S1["t_max"](0) == 0.98 and S1["t_max"](8000) == 0.50
    assert S1["t_max"](4000) == pytest.approx(0.74)
    assert S1["lambda_reg"](0) == 1e4 and S1["lambda_reg"](8000) == 10.0
    s2 = S2["lambda_reg"]
    assert s2(15000) == 1000.0 and s2(30000) == 10.0 and s2(22500) == pytest.approx(505.0)


def test_scaled_and_shifted():
    r = S1["lambda_reg"].scaled(300 / 15000)  # 8k of 15k -> 160 of 300
    assert r.end_step == pytest.approx(160) and r(160) == 10.0 and r(0) == 1e4
    assert r(80) == pytest.approx((1e4 + 10) / 2)
    sh = Ramp(0, 0.0, 1.0, 10).shifted(5)
    assert sh(5) == 0.0 and sh(15) == 1.0


def test_curriculum_maps_official_timeline():
    total, s1 = 500, 150  # 0.3 of the run, as 15k of 50k
    sch = CurriculumSchedules(total, s1)
    assert sch.t_range(0) == (0.98, 0.98) and sch.lambda_reg(0) == 1e4
    f1 = s1 / 15000  # stage-1 ramps end at 8k * f1 = 80 steps
    assert sch.t_range(80) == pytest.approx((0.02, 0.50)) and sch.lambda_reg(int(8000 * f1)) == 10.0
    assert sch.stage(s1 - 1) == 1 and sch.stage(s1) == 2
    # stage 2 starts like the official resume at 15k: t ramps over 0-40k evaluated at 15k, lambda 1000
    assert sch.t_range(s1) == pytest.approx((0.98 - 0.96 * 15 / 40, 0.98 - 0.48 * 15 / 40))
    assert sch.lambda_reg(s1) == 1000.0
    # official 30k -> lambda 10; official 40k -> t at its end values; official 50k -> the last step
    f2 = (total - s1) / 35000
    assert sch.lambda_reg(s1 + 15000 * f2) == pytest.approx(10.0)
    assert sch.t_range(s1 + 25000 * f2) == pytest.approx((0.02, 0.50))
    assert sch.t_range(total) == pytest.approx((0.02, 0.50))
    for s in range(total):  # always a valid range
        lo, hi = sch.t_range(s)
        assert 0.0 <= lo <= hi <= 1.0 and 10.0 <= sch.lambda_reg(s) <= 1e4


def test_curriculum_without_stage2():
    sch = CurriculumSchedules(100, 100)
    assert sch.stage(99) == 1 and sch.lambda_reg(99) == 10.0


def test_bad_values_raise():
    with pytest.raises(ValueError, match="end_step"):
        Ramp(10, 0.0, 1.0, 5)
    with pytest.raises(ValueError, match="finite"):
        Ramp(0, float("nan"), 1.0, 5)
    with pytest.raises(ValueError, match="finite"):
        Ramp(0, "a", 1.0, 5)
    with pytest.raises(ValueError, match="scale factor"):
        Ramp(0, 0.0, 1.0, 5).scaled(0)
    with pytest.raises(ValueError, match="stage1_steps"):
        CurriculumSchedules(100, 101)
    with pytest.raises(ValueError, match="total_steps"):
        CurriculumSchedules(0, 0)
