"""Demonstration collection (atomic files, resume, manifest) and the training-window loader."""

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from tsmask_lite.pipeline.collect import collect, episode_path  # noqa: E402
from tsmask_lite.pipeline.data import DemonstrationDataset, load_episode  # noqa: E402

TASK = "object/red_cube_in_bin"


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    collect(out, [TASK], episodes=2, seed=0, noise=0.3)
    return out


def test_collect_writes_episodes_and_manifest(dataset_dir):
    manifest = json.loads((dataset_dir / "manifest.json").read_text())
    assert manifest["schema_version"] == 1 and manifest["seed"] == 0 and len(manifest["episodes"]) == 2
    assert all(e["success"] for e in manifest["episodes"]), "the expert solves these layouts"
    assert set(manifest["normalizer"]) == {"method", "low", "high"} and len(manifest["normalizer"]["low"]) == 4
    ep = load_episode(episode_path(dataset_dir, TASK, 0))
    assert ep["front"].dtype == np.uint8 and ep["front"].shape[1:] == (64, 64, 3)
    assert len(ep["actions"]) == len(ep["front"]) == len(ep["proprio"])
    assert str(ep["instruction"]) == "put the red cube in the bin"
    assert not list((dataset_dir / "episodes").glob("*.tmp*")), "no temporary files left"


def test_collect_resumes_without_redoing_work(dataset_dir):
    path = episode_path(dataset_dir, TASK, 0)
    before = path.stat().st_mtime_ns
    path.with_name("gone").write_bytes(b"")  # unrelated file: ignored
    episode_path(dataset_dir, TASK, 1).unlink()   # as if the run had been killed before episode 1
    collect(dataset_dir, [TASK], episodes=2, seed=0, noise=0.3)
    assert path.stat().st_mtime_ns == before, "a finished episode is not recorded again"
    assert episode_path(dataset_dir, TASK, 1).exists()


def test_collect_removes_the_half_written_files_a_killed_run_left(dataset_dir):
    leftover = episode_path(dataset_dir, TASK, 1).with_name("x__0001.npz.abc123.tmp.npz")   # as atomic_path names them
    leftover.write_bytes(b"half an episode")
    collect(dataset_dir, [TASK], episodes=2, seed=0, noise=0.3)
    assert not leftover.exists() and not list(dataset_dir.rglob("*.tmp.npz"))


def test_a_rerun_with_other_settings_is_refused_and_other_tasks_stay_listed(tmp_path):
    other = "spatial/left_cube_in_bin"
    collect(tmp_path, [TASK, other], episodes=1, seed=0, noise=0.3)
    before = json.loads((tmp_path / "manifest.json").read_text())
    for change, named in ((dict(seed=1), "seed 0 (this run: 1)"), (dict(noise=0.1), "noise 0.3 (this run: 0.1)"),
                          (dict(image_size=32), "image_size 64 (this run: 32)")):
        with pytest.raises(ValueError, match=named.replace("(", r"\(").replace(")", r"\)")):
            collect(tmp_path, [TASK], **{"episodes": 1, "seed": 0, "noise": 0.3, **change})
    assert json.loads((tmp_path / "manifest.json").read_text()) == before, "a refused run changes nothing"
    collect(tmp_path, [TASK], episodes=2, seed=0, noise=0.3)          # one task, one more episode
    after = json.loads((tmp_path / "manifest.json").read_text())
    assert after["tasks"] == [TASK, other]
    assert [e["file"] for e in after["episodes"]] == [
        "episodes/object__red_cube_in_bin__0000.npz", "episodes/object__red_cube_in_bin__0001.npz",
        "episodes/spatial__left_cube_in_bin__0000.npz"]
    # killed before any manifest was written: the settings file made when collection started still guards it
    fresh = tmp_path / "fresh"
    collect(fresh, [TASK], episodes=1, seed=0, noise=0.3)
    (fresh / "manifest.json").unlink()
    with pytest.raises(ValueError, match="seed 0"):
        collect(fresh, [TASK], episodes=1, seed=4, noise=0.3)
    # a folder written before cameras were recorded holds LIBERO-mini's: dm_control's tasks may not join it
    settings = json.loads((fresh / "collect_settings.json").read_text())
    (fresh / "collect_settings.json").write_text(json.dumps({k: settings[k] for k in settings
                                                             if k not in ("cameras", "action_dim")}))
    with pytest.raises(ValueError, match=r"cameras \['front', 'wrist'\] \(this run: \['front', 'left'\]\)"):
        collect(fresh, ["dmc/reach_site"], episodes=1, seed=0, noise=0.3, image_size=64)


def test_a_manifest_without_its_normaliser_names_the_fix(dataset_dir, tmp_path):
    manifest = json.loads((dataset_dir / "manifest.json").read_text())
    del manifest["normalizer"]
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"lacks \['normalizer'\].*tsmask_lite.collect --out"):
        DemonstrationDataset(tmp_path)


def test_same_seed_same_data(dataset_dir, tmp_path):
    collect(tmp_path, [TASK], episodes=1, seed=0, noise=0.3)
    a, b = load_episode(episode_path(dataset_dir, TASK, 0)), load_episode(episode_path(tmp_path, TASK, 0))
    assert np.array_equal(a["actions"], b["actions"]) and np.array_equal(a["front"], b["front"])


def test_windows_are_normalised_chunks_with_validity(dataset_dir):
    ds = DemonstrationDataset(dataset_dir, T=8)
    n0 = len(ds.episodes[0]["actions"])
    assert len(ds) == sum(len(e["actions"]) for e in ds.episodes)
    item = ds[0]
    assert item["actions"].shape == (8, 4) and item["tokens"].dtype == torch.int64
    assert item["actions"].abs().max() <= 1 and item["valid"].all()
    assert item["front"].shape == (3, 64, 64) and item["front"].dtype == torch.uint8
    last = ds[n0 - 1]
    assert last["valid"].tolist() == [True] + [False] * 7, "padding past the episode end is marked"
    assert torch.equal(last["actions"][1:], last["actions"][:1].expand(7, -1)), "padded with the last action"
    assert 0 < ds.chunks_crossing_end() < 0.5
    words = ds.words.decode(item["instruction_ids"][None])[0]
    assert words == "put the red cube in the bin"


def test_corrupt_files_are_named(dataset_dir, tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(episode_path(dataset_dir, TASK, 0).read_bytes()[:500])
    with pytest.raises(ValueError, match="bad.npz is corrupt or truncated"):
        load_episode(bad)
    partial = tmp_path / "partial.npz"
    np.savez(partial, actions=np.zeros((3, 4), np.float32))
    with pytest.raises(ValueError, match="partial.npz lacks"):
        load_episode(partial)
    with pytest.raises(ValueError, match="manifest"):
        DemonstrationDataset(tmp_path)


def test_batch_equals_items_and_select_filters_episodes():
    from tsmask_lite.pipeline.data import DemonstrationDataset

    ds = DemonstrationDataset("data/sample", T=8)
    idx = [0, 5, len(ds) - 1]
    batch = ds.batch(idx)
    for row, i in enumerate(idx):
        item = ds[i]
        for key, value in item.items():
            assert torch.equal(batch[key][row], value), key
    assert not batch["valid"][2, 1:].any() and batch["valid"][2, 0]
    spatial = DemonstrationDataset("data/sample", T=8, select=lambda e: e["task"].startswith("spatial/"))
    assert {str(ep["task"]).split("/")[0] for ep in spatial.episodes} == {"spatial"}
    with pytest.raises(ValueError, match="no episodes"):
        DemonstrationDataset("data/sample", select=lambda e: False)
    with pytest.raises(IndexError):
        ds.batch([len(ds)])


def test_episode_images_are_views_of_the_frames():
    ds = DemonstrationDataset("data/sample", T=8)
    last = ds.episodes[-1]
    for key in ("front", "wrist", "proprio"):
        assert np.shares_memory(last[key], ds.frames[key]), f"{key} is held twice in memory"
        raw = load_episode(ds.root / ds.entries[-1]["file"])[key]
        assert np.array_equal(last[key], raw), f"{key} of the last episode is not its own frames"
