"""The gates' chi-square quantiles against scipy's."""

from __future__ import annotations

import pytest
from scipy.stats import chi2 as scipy_chi2

from viewplan_ros.core import chi2, ekf
from viewplan_ros.evaluation import truth


@pytest.mark.parametrize('dof', [1, 2, 3, 4, 6, 8, 10, 12, 14, 16, 18, 20])
def test_tabulated_quantiles_are_scipys(dof: int) -> None:
    assert chi2.chi2_999(dof) == pytest.approx(scipy_chi2.ppf(0.999, dof), rel=1e-9)


@pytest.mark.parametrize(('dof', 'rel'), [(5, 1.2e-2), (7, 9e-3), (22, 3e-3), (40, 3e-3)])
def test_wilson_hilferty_beyond_the_table(dof: int, rel: float) -> None:
    assert chi2.chi2_999(dof) == pytest.approx(scipy_chi2.ppf(0.999, dof), rel=rel)


def test_the_3_sigma_quantiles() -> None:
    p = scipy_chi2.cdf(9.0, 1)  # the probability inside 3 sigma
    assert chi2.CHI2_3SIGMA_2DOF == pytest.approx(scipy_chi2.ppf(p, 2), abs=1e-3)
    assert chi2.CHI2_3SIGMA_3DOF == pytest.approx(scipy_chi2.ppf(p, 3), abs=1e-3)


def test_every_gate_takes_its_figure_from_here() -> None:
    assert ekf.GATE_CHI2_999 == chi2.CHI2_999_2DOF == chi2.chi2_999(2)
    assert ekf.LONE_GATE_CHI2 == chi2.CHI2_95_2DOF == pytest.approx(scipy_chi2.ppf(0.95, 2))
    assert truth.NEES_CHI2_999_3DOF == chi2.CHI2_999_3DOF == chi2.chi2_999(3)
    assert truth.WRONG_ASSOCIATION_CHI2 == chi2.CHI2_999_2DOF
