"""data_utils.load_dataset's dispatch to the layout modules, on small generated trees."""

import pytest

import data_utils
from data_utils import cmu, datasets, h36m, synthetic


def test_every_dataset_has_a_layout_with_the_same_parts():
    for name in data_utils.DATASETS:
        module = datasets.layout(name)
        for part in ("ACTIONS", "TOP", "GENERATED", "root", "parse_holdout", "holdout_name",
                     "file_lists", "coverage_action", "test_windows", "validation_windows"):
            assert hasattr(module, part), (name, part)
    assert datasets.layout("h36m") is h36m and datasets.layout("cmu") is cmu
    assert datasets.layout("synthetic") is synthetic
    with pytest.raises(ValueError, match="unknown dataset 'kth'"):
        datasets.layout("kth")


def test_holdouts_per_layout():
    assert data_utils.parse_validation("S11", "h36m") == 11
    assert data_utils.parse_validation("9", "synthetic") == 9
    assert data_utils.parse_validation("5", "cmu") == 5
    with pytest.raises(ValueError, match="S5 is the test subject"):
        data_utils.parse_validation("S5", "h36m")
    with pytest.raises(ValueError, match="training trial number"):
        data_utils.parse_validation("S11", "cmu")


class _Source:
    def __init__(self, present):
        self.present = set(present)

    def locate(self, rel):
        return rel if rel in self.present else None


def test_file_lists_hold_out_the_validation_files():
    train, test, validation = h36m.file_lists(_Source([]), ("walking",), 11)
    assert all(key[0] != 11 for key, _ in train) and len(train) == 10
    assert [key for key, _ in validation] == [(11, "walking", 1), (11, "walking", 2)]
    assert [rel for _, rel in test] == ["dataset/S5/walking_1.txt", "dataset/S5/walking_2.txt"]
    # CMU takes the extra walking trials a release has, and holds trial 5 out.
    extra = _Source([cmu.train_relpath("walking", 6), cmu.train_relpath("walking", 7)])
    train, test, validation = cmu.file_lists(extra, ("walking",), 5)
    assert [key[1] for key, _ in train] == [1, 2, 3, 4, 6, 7]
    assert validation == [(("walking", 5), "train/walking/walking_5.txt")]
    assert cmu.coverage_action(("walking", 3)) == "walking"
    assert h36m.coverage_action((1, "walking", 2)) == "walking"


def test_synthetic_loads_through_the_h36m_layout(synthetic_dataset):
    ds = synthetic_dataset
    assert ds.name == "synthetic" and set(ds.test) == set(synthetic.ACTIONS)
    assert ds.train_names[0].startswith("h3.6m/dataset/S1/")
    assert all(c["files"] == c["expected"] for c in ds.train_coverage.values())
