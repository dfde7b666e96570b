"""Pinned closed-loop results: short runs of S1, S2, S4, a 4-robot S2 campaign and the Panda,
whose tracking RMSE, minimum true clearance and final state and input must not move when the
loop, the controller or the estimation are restructured (issue 21: behaviour unchanged).

The reference values were recorded on the code before the loop emitted records and before the
controller's state was made explicit. Tolerance: every run is 10 to 20 samples of float64
arithmetic through a damped Gauss–Newton solve; a different BLAS (or CPU) changes the last bits
(1e-16 relative) of matrix products, which the loop and the solver's iterations may amplify by a
few orders over so few samples, so rtol = 1e-7 with atol = 1e-9 (rad, V, m) leaves the bitwise
behaviour of BLAS free while any change of the algorithm (a term, an order of updates, an offset
applied one sample late) moves them by far more.
"""

from __future__ import annotations

import numpy as np
import pytest

import nnmpc

RTOL, ATOL = 1e-7, 1e-9

#: name → (overrides, reference values per robot: tracking RMSE m, min clearance m, θ at the
#: last sample rad, u at the last sample)
PINNED: dict[str, tuple[list[str], dict[str, list]]] = {
    "s1_fig6": (
        ["experiment=paper_fig6", "scenario.duration=8", "scenario.reference.hold=1"],
        {"rmse": [0.1736897888226694], "clearance": [0.049528950830641044],
         "theta": [[-0.06522991737363047, 0.9935773635567995, -1.571456664015997, 2.170916783255768]],
         "u": [[5.369871480521612, 7.213011908810911, 0.3937673298036852, -0.9118287604525867]]}),
    "s2_fig15": (
        ["experiment=paper_fig15", "scenario.duration=8", "scenario.reference.hold=1",
         "scenario.spheres.sphere.t0=1"],
        {"rmse": [0.17758408770012282], "clearance": [0.04915956224611137],
         "theta": [[-0.06411983578752943, 0.9229305316221913, -1.436675496679745, 2.251349383988128]],
         "u": [[4.609000227148373, -23.736409921361634, 9.931792712758337, 0.09707050655180632]]}),
    "s4_fig28": (
        ["experiment=paper_fig28", "scenario.duration=8", "scenario.reference.hold=1",
         "scenario.mass_change.time=3"],
        {"rmse": [0.17398091150045977], "clearance": [0.042783803926645006],
         "theta": [[-0.06361686117113091, 0.9968943023843905, -1.554599762052655, 2.1735465692371614]],
         "u": [[4.5745146861932575, 8.113136459337301, 4.307641595369096, -1.7405322794890206]]}),
    "campaign_s2": (
        ["experiment=campaign_s2", "campaign.robots=4", "scenario.duration=5", "scenario.reference.hold=1"],
        {"rmse": [0.2200656170674281, 0.21639080727471505, 0.2579871862707748, 0.24100825656357636],
         "clearance": [0.04874801993630862, 0.049825870153185084, 0.04959138260904218, 0.04943573069422591],
         "theta": [[-0.2377307557661804, 0.967783533637415, -1.4595548044171385, 2.1206245937798927],
                   [-0.23384773740128761, 0.9336256865329594, -1.4202236136157709, 2.1674171006309257],
                   [-0.1550230490027532, 0.9141787904365192, -1.3268732888477184, 2.183924047852841],
                   [-0.19800304679156364, 1.0795395425642949, -1.4786579296556235, 1.931153243157646]],
         "u": [[9.058038417128154, 0.2833208462259994, 4.020768611970803, 2.097023586897638],
               [12.648477287579755, 11.289082249076417, 0.8918957413607762, -0.7161100655710706],
               [0.09232806325345722, -22.372182180330842, 6.948805783795308, 4.508857499936699],
               [24.0, -24.0, 6.290251906662372, 4.674216159012828]]}),
    "panda_dynamic": (
        ["experiment=panda_dynamic", "scenario.duration=2", "scenario.reference.hold=0.5",
         "adaptation=lyapunov", "disturbance=input"],  # the law and estimate the pins were recorded with
        {"rmse": [0.002197118435478553], "clearance": [0.03358180107275548],
         "theta": [[0.723290165641869, -0.683893202037827, -0.948140583248877, -2.089791136380821,
                    0.4721209511152041, 1.836883975707729, 0.6225700185967298]],
         "u": [[-0.009008152677298572, 0.015375454502195353, 0.16402553448427337, -0.06815858576951846,
                0.022867345336278738, 0.0782154168896137, 0.019957172265195937]]}),
}


@pytest.mark.parametrize("name", list(PINNED))
def test_a_short_closed_loop_run_is_pinned(name, tmp_path):
    overrides, ref = PINNED[name]
    r = nnmpc.run([*overrides, "progress=false", "logger.enabled=false"], run_dir=tmp_path)
    m, ts = r.metrics, r.timeseries
    robots = m["robots"] if "robots" in m else [m]
    theta, u = (ts["theta"][:, -1], ts["u"][:, -1]) if "robots" in m else (ts["theta"][None, -1], ts["u"][None, -1])
    assert m["complete"] is True
    np.testing.assert_allclose([x["tracking_rmse_m"] for x in robots], ref["rmse"], rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose([x["min_clearance_m"] for x in robots], ref["clearance"], rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(theta, ref["theta"], rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(u, ref["u"], rtol=RTOL, atol=ATOL)
