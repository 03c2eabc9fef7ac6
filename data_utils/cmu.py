"""CMU mocap, the 8-action subset of Li et al. 2018 (``cmu_mocap.zip``).

Layout: ``cmu_mocap/{train,test}/{action}/{action}_{i}.txt``, 117 columns (root
position + 38 joints x expmap). Training trials 1..5 (more for walking when
present), one test trial ``{action}_1.txt``.
"""

ACTIONS = ("basketball", "basketball_signal", "directing_traffic", "jumping", "running",
           "soccer", "walking", "washwindow")
TRAIN_TRIALS = (1, 2, 3, 4, 5)
NUM_DIMS = 117
TOP = "cmu_mocap"


def train_relpath(action, trial):
    return f"train/{action}/{action}_{trial}.txt"


def test_relpath(action):
    return f"test/{action}/{action}_1.txt"
