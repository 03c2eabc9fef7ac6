"""Human3.6M in exponential-map form (the ``h3.6m.zip`` release).

Layout: ``h3.6m/dataset/S{subject}/{action}_{subaction}.txt``, 50 Hz, 99 columns
(root position + 32 joints x expmap). Protocol of Martinez et al. 2017: train on
S1, S6, S7, S8, S9, S11, test on S5 sub-actions 1 and 2.
"""

ACTIONS = ("walking", "eating", "smoking", "discussion", "directions", "greeting",
           "phoning", "posing", "purchases", "sitting", "sittingdown", "takingphoto",
           "waiting", "walkingdog", "walkingtogether")
TRAIN_SUBJECTS = (1, 6, 7, 8, 9, 11)
TEST_SUBJECT = 5
SUBACTIONS = (1, 2)
NUM_DIMS = 99
TOP = "h3.6m"


def relpath(subject, action, subaction):
    """Path of a sequence below the release's top folder."""
    return f"dataset/S{subject}/{action}_{subaction}.txt"
