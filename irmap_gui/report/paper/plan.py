"""What the paper experiment runs, and the margins its claims are judged by.

The constants are set once here and printed in the report; the margins are
explained in :mod:`irmap_gui.report.paper`'s docstring.
"""

from dataclasses import dataclass

from irmap_gui.core.settings import MAPPINGS_SIMPLEST_FIRST

#: Seed of the corrector's training restarts.
DEFAULT_SEED = 0
#: Restarts of the training (``irmap calibrate``'s default).
DEFAULT_RESTARTS = 8

MAPPINGS = MAPPINGS_SIMPLEST_FIRST
#: Correctors compared: trained from the calibration run, the published network, none.
CORRECTORS = ("trained", "published", "raw")
#: The mapper's default no-return rule, used by every main map and verdict ...
DEFAULT_NO_RETURN = "skip"
#: ... and the alternative shown beside it in claim 3 and the sweep.
ALTERNATIVE_NO_RETURN = "pass"
NO_RETURN_RULES = (DEFAULT_NO_RETURN, ALTERNATIVE_NO_RETURN)

#: Claim 1: held-out RMS after correction below this fraction of the raw RMS ...
CLAIM1_RMS_FRACTION = 1.0 / 3.0
#: ... and the maximum error below this fraction of the raw maximum.
CLAIM1_MAX_FRACTION = 0.5
#: Claim 2: F1 of bayes (one-cell tolerance) at least this much above direct's ...
CLAIM2_F1_GAIN = 0.1
#: ... and its precision (one-cell tolerance) at least this much above direct's.
CLAIM2_PRECISION_GAIN = 0.1
#: Claim 3: depth of the band behind cabinet B that is also counted (cm).
BEHIND_CM = 60.0

#: The α × R_max sweep of the report.
SWEEP_ALPHAS = (0.02, 0.05, 0.1, 0.2, 0.4)
SWEEP_R_MAX_CM = (150.0, 200.0, 250.0, 300.0)

# -- beyond the lecture room: the bundled worlds and drifting odometry ----------------------

#: The worlds simulated at report time beside the lecture room's bundled run
#: (``resources/worlds``, ``docs/worlds.md``), each with its standard run.
WORLDS = ("office_thin", "corridor_doors", "cluttered_lab", "loop_ring")
#: Seed of the worlds' simulated runs (``docs/worlds.md``'s standard runs).
WORLD_SEED = 1
#: Seed of the drift runs (the figures of issue 11 and ``benchmarks/bench_pose.py``).
DRIFT_SEED = 7
#: Odometry error levels of the drift section: (label, distance scale error, heading drift deg/m).
DRIFT_LEVELS = (("exact", 0.0, 0.0), ("0.5 %, 0.25 °/m", 0.005, 0.25),
                ("2 %, 1 °/m", 0.02, 1.0), ("5 %, 2 °/m", 0.05, 2.0))
#: The report maps every scan from one pose, as the paper does (``MapperSettings.deskew``
#: off; the app's default is on): ``irmap paper --deskew on`` judges the claims otherwise.
PAPER_DESKEW = False

#: Pose sources compared under drift (``MapperSettings.pose``).
DRIFT_POSES = ("odometry", "match", "slam")
#: The drift level at which the claims are judged again, with ``match`` poses.
JUDGED_DRIFT = (0.02, 1.0)
JUDGED_DRIFT_POSE = "match"
#: The loop world and the drift of its before / after pictures.
LOOP_WORLD = "loop_ring"
LOOP_DRIFT = (0.02, 1.0)
#: Claim 1 on a world's run: readings binned by true distance (cm), bins with fewer
#: readings than this are left out, and readings further than this from the truth
#: (cm; mirrored beams, mixed edges) are not range errors of the nonlinearity.
RANGE_BIN_CM = 10.0
RANGE_BIN_MIN = 30
RANGE_OUTLIER_CM = 40.0


@dataclass(frozen=True)
class WorldsPlan:
    """What ``irmap paper`` runs beyond the lecture room's bundled run.

    Attributes
    ----------
    worlds : tuple of str
        Worlds simulated and judged (default :data:`WORLDS`; empty for none).
    scans : int or None
        At most this many scans per simulated run (default: each world's
        standard run); a test's small configuration.
    drift : bool
        Also the drift section (lecture room at :data:`DRIFT_LEVELS`, the loop world).
    drift_levels, drift_poses : tuple
    deskew : bool
        Map with ``MapperSettings.deskew`` (off: as the paper maps, one pose per scan).
    """

    worlds: tuple = WORLDS
    scans: int | None = None
    drift: bool = True
    drift_levels: tuple = DRIFT_LEVELS
    drift_poses: tuple = DRIFT_POSES
    deskew: bool = PAPER_DESKEW
