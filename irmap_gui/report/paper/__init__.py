"""The paper's experiment, end to end: numbers, claim verdicts and the report.

Qt-free. :func:`reproduce` (:mod:`.experiment`) runs the bundled calibration
runs and the paper-experiment run through the project's own pipeline (the
replay, the calibration and training of :mod:`irmap_gui.core.calibration`,
the :class:`~irmap_gui.core.mapper.Mapper`, the scoring of
:func:`irmap_gui.pipeline.offline.score_map`) and returns a
:class:`PaperResult`: every measure and, per claim of the paper, whether it
holds and by how much (:mod:`.verdicts`). :func:`write_report`
(:mod:`.markdown`) draws the figures (:mod:`.figures`, matplotlib's Agg
canvas, imported inside the functions) and writes the Markdown report. The
constants and margins are in :mod:`.plan`.

The two are separate so that a test can compute the verdicts without
drawing anything, and can pass a deliberately broken piece (a corrector that
corrects nothing, a sensor model whose false stops are as likely as its
detections) through the parameters of :func:`reproduce` to see a claim
reported as not holding.

Margins (also printed in the report):

* claim 1 holds when the trained corrector's RMS error on the held-out run
  is below 1/3 of the raw RMS and its maximum error below 1/2 of the raw
  maximum;
* claim 2 holds when the Bayesian map (trained corrector) scores an F1 at
  least 0.1 above the direct map's and a precision at least 0.1 above it,
  both at ``irmap evaluate``'s one-cell tolerance (the exact-cell F1 and the
  holes are reported, not judged);
* claim 3 holds, for a no-return rule, when the paper's model wrongly frees
  fewer cells in and behind cabinet B than direct mapping and maps region B
  at least as well by its F1 at the one-cell tolerance (the face found,
  without phantom cells).

Every map uses the mapper's default no-return rule (:data:`DEFAULT_NO_RETURN`,
``skip``) unless it is claim 3's or the sweep's alternative (``pass``).
"""

from irmap_gui.report.paper.experiment import (MapRun, PaperInputs, PaperResult, bundled_logs,
                                               load_inputs, reproduce)
from irmap_gui.report.paper.figures import plot_cabinet, plot_map_zoom, plot_maps, plot_sweep
from irmap_gui.report.paper.markdown import write_report
from irmap_gui.report.paper.plan import (
    ALTERNATIVE_NO_RETURN, BEHIND_CM, CLAIM1_MAX_FRACTION, CLAIM1_RMS_FRACTION, CLAIM2_F1_GAIN,
    CLAIM2_PRECISION_GAIN, CORRECTORS, DEFAULT_NO_RETURN, DEFAULT_RESTARTS, DEFAULT_SEED, MAPPINGS,
    NO_RETURN_RULES, SWEEP_ALPHAS, SWEEP_R_MAX_CM)
from irmap_gui.report.paper.verdicts import Claim, cabinet_masks, cabinet_scores, judge
from irmap_gui.report.paper.worlds import (WorldRun, WorldsResult, exit_claims_hold,
                                           reproduce_worlds)

__all__ = [
    "ALTERNATIVE_NO_RETURN", "BEHIND_CM", "CLAIM1_MAX_FRACTION", "CLAIM1_RMS_FRACTION",
    "CLAIM2_F1_GAIN", "CLAIM2_PRECISION_GAIN", "CORRECTORS", "DEFAULT_NO_RETURN",
    "DEFAULT_RESTARTS", "DEFAULT_SEED", "MAPPINGS", "NO_RETURN_RULES", "SWEEP_ALPHAS",
    "SWEEP_R_MAX_CM", "Claim", "MapRun", "PaperInputs", "PaperResult", "WorldRun",
    "WorldsResult", "bundled_logs", "exit_claims_hold", "reproduce_worlds",
    "cabinet_masks", "cabinet_scores", "judge", "load_inputs", "plot_cabinet", "plot_map_zoom",
    "plot_maps", "plot_sweep", "reproduce", "write_report",
]
