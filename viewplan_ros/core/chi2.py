"""The chi-square quantiles the gates use, in one place, without scipy at import.

* :func:`chi2_999`: the 99.9 % quantile by degrees of freedom (a correct observation fails it 1
  in 1000): the localizer's gates and joint checks, the truth checks of the evaluation;
* :data:`CHI2_3SIGMA_2DOF`, :data:`CHI2_3SIGMA_3DOF`: the quantiles at the 3-sigma probability
  0.9973, the detector's windows and pose hypotheses (section 4);
* :data:`CHI2_95_2DOF`: the 95 % quantile, 2 degrees of freedom, the localizer's gate on a
  landmark fused alone (:data:`viewplan_ros.core.ekf.LONE_GATE_CHI2`).

``test_chi2`` checks every figure against ``scipy.stats.chi2.ppf``.
"""

from __future__ import annotations

import math

# 99.9 % quantiles by degrees of freedom (2 per landmark; 3 for a pose)
_CHI2_999 = {
    1: 10.827566170662733, 2: 13.815510557964274, 3: 16.266236196238129,
    4: 18.46682695290317, 6: 22.457744484825323, 8: 26.12448155837614,
    10: 29.588298445074418, 12: 32.90949040736021, 14: 36.12327368039813,
    16: 39.25235479620648, 18: 42.31239633167996, 20: 45.31474661812586,
}  # fmt: skip
# the standard normal's 99.9 % quantile
_Z_999 = 3.090232306167813

CHI2_999_2DOF = _CHI2_999[2]
CHI2_999_3DOF = _CHI2_999[3]
# quantiles at the 3-sigma probability 0.9973 for 2 and 3 degrees of freedom
CHI2_3SIGMA_2DOF = 11.829
CHI2_3SIGMA_3DOF = 14.156
# the 95 % quantile for 2 degrees of freedom (-2 ln 0.05)
CHI2_95_2DOF = 5.991464547107979


def chi2_999(dof: int) -> float:
    """The chi-square quantile at 99.9 % for ``dof`` degrees of freedom: tabulated for 1-4 and
    the even ones up to 20 (the gates' own), Wilson-Hilferty for the others (1.2 % high at 5
    degrees of freedom, within 0.3 % from 22 on)."""
    if dof in _CHI2_999:
        return _CHI2_999[dof]
    h = 2.0 / (9.0 * dof)
    return float(dof * (1.0 - h + _Z_999 * math.sqrt(h)) ** 3)


__all__ = [
    'CHI2_3SIGMA_2DOF',
    'CHI2_3SIGMA_3DOF',
    'CHI2_95_2DOF',
    'CHI2_999_2DOF',
    'CHI2_999_3DOF',
    'chi2_999',
]
