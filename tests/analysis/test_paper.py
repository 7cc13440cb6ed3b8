"""The paper's analyses as commands: embeddings before/after a CLIP projection, Table II's PR
ratios for both CLIP variants, Table I probes from a label file, Fig. 4's temporal cosine
similarity, PC1 against contact and Fig. 7's per-step attention mass."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import tactile_zoo as tz
from tactile_zoo.analysis import attention_mass, linear_probe, participation_ratio
from tactile_zoo.analysis.embeddings import embed_episodes, load_encoder, load_fusion
from tactile_zoo.analysis.paper import (
    attention_over_episode,
    label_column,
    pc1_correlation,
    probe_scores,
    read_labels,
    temporal_similarity,
    write_labels,
)
from tactile_zoo.cli import main
from tactile_zoo.data import Episode, write_episode

from ..act.tiny import station_policy, tiny_batch, tiny_policy
from ..training.clip_worker import tiny_episodes


@pytest.fixture(scope="module")
def clip_exports(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Path]]:
    """Episodes on disk and a CLIP-R and a CLIP-T export (``fusion/`` + ``tactile_encoder/``,
    as a CLIP pretraining writes them) of a tiny ResNet-18, each with its own projection.
    The projections are random, not pretrained: what is checked is the PR computation."""
    root = tmp_path_factory.mktemp("clip")
    folder = root / "episodes"
    for i, ep in enumerate(tiny_episodes(per_task=2, length=20)):
        write_episode(folder / f"episode_{i:06d}.hdf5", ep)
    exports = {}
    for seed, variant in enumerate(("clip_r", "clip_t")):
        torch.manual_seed(seed)
        encoder = tz.create_encoder("resnet18", img_size=(16, 16))
        fusion = tz.create_fusion(variant, dim=16, tactile_dim=encoder.embed_dim)
        encoder.save_pretrained(root / variant / "tactile_encoder")
        fusion.save_pretrained(root / variant / "fusion")
        exports[variant] = root / variant
    return folder, exports


@pytest.mark.slow  # ~15 s on the shared CPU: two encoders over 160 frames, twice
def test_pr_ratios_for_both_clip_variants(clip_exports, tmp_path: Path) -> None:
    folder, exports = clip_exports
    out = tmp_path / "pr"
    args = ["analyze", "pr", "--episodes", str(folder), "--background-frames", "5", "--out"]
    clips = [f"resnet18/{v}={p}" for v, p in exports.items()]
    assert main([*args, str(out), "--no-figures", "--clip", *clips]) == 0
    rows = json.loads((out / "participation.json").read_text())
    assert [(r["encoder"], r["variant"]) for r in rows] == [
        ("resnet18", "clip_r"),
        ("resnet18", "clip_t"),
    ]
    for row, export in zip(rows, exports.values(), strict=True):
        emb = embed_episodes(
            load_encoder(export), folder, fusion=load_fusion(export), num_background_frames=5
        )
        assert emb.projected is not None and emb.projected.shape == (len(emb), 16)
        assert row["pr_before"] == pytest.approx(participation_ratio(emb.pooled))
        assert row["pr_after"] == pytest.approx(participation_ratio(emb.projected))
        assert row["ratio"] == pytest.approx(row["pr_after"] / row["pr_before"])
        assert row["frames"] == 4 * 20 * 2  # episodes x frames x sensors
    assert "| resnet18 | clip_t |" in (out / "participation.md").read_text()
    # Each variant's own encoder and projection were used.
    assert rows[0]["pr_before"] != rows[1]["pr_before"]


def test_pc1_correlation_command(clip_exports, tmp_path: Path) -> None:
    folder, exports = clip_exports
    out = tmp_path / "pc1"
    clip = f"resnet18/clip_r={exports['clip_r']}"
    assert (
        main(
            [
                "analyze",
                "pc1",
                "--episodes",
                str(folder),
                "--background-frames",
                "5",
                "--out",
                str(out),
                "--no-figures",
                "--clip",
                clip,
            ]
        )
        == 0
    )
    (row,) = json.loads((out / "pc1.json").read_text())
    assert 0.0 <= row["before"] <= 1.0 and 0.0 <= row["after"] <= 1.0


def test_pc1_correlation_finds_a_planted_component() -> None:
    rng = np.random.default_rng(0)
    contact = rng.uniform(0, 10, 200)
    noise = rng.normal(size=(200, 6))
    # PC1 of "after" is the contact axis; "before" hides it under a larger unrelated axis.
    after = noise * 0.1
    after[:, 0] += contact
    before = noise * 0.1
    before[:, 1] += rng.normal(size=200) * 30
    before[:, 0] += contact * 0.1
    from tactile_zoo.analysis.embeddings import FrameEmbeddings

    emb = FrameEmbeddings(["e"] * 200, ["s"] * 200, np.arange(200), before, after, contact)
    corr = pc1_correlation(emb)
    assert corr["after"] > 0.99 and corr["before"] < 0.3


def test_labels_file_round_trip_and_errors(tmp_path: Path) -> None:
    rows = [
        {"episode": "ep", "frame": i, "contact_force": 0.5 * i, "stiffness": ""} for i in range(3)
    ]
    path = write_labels(tmp_path / "labels.csv", rows)
    labels = read_labels(path)
    assert labels["contact_force"][("ep", 2)] == 1.0 and labels["stiffness"] == {}
    (tmp_path / "bad.csv").write_text("episode,frame,force\nep,0,x\n")
    with pytest.raises(ValueError, match=r"bad\.csv:2"):
        read_labels(tmp_path / "bad.csv")
    (tmp_path / "cols.csv").write_text("ep,force\n")
    with pytest.raises(ValueError, match="expected the columns episode, frame"):
        read_labels(tmp_path / "cols.csv")
    from tactile_zoo.analysis.embeddings import FrameEmbeddings

    emb = FrameEmbeddings(["ep"] * 4, ["s"] * 4, np.arange(4), np.zeros((4, 2)), None, np.zeros(4))
    with pytest.raises(ValueError, match="1 of 4 frames have no value"):
        label_column(emb, labels, "contact_force")
    with pytest.raises(KeyError, match="the label file has"):
        label_column(emb, labels, "stage")


def _contact_episodes(n: int = 5, length: int = 30, seed: int = 0) -> tuple[list[Episode], list]:
    """Episodes whose tactile frames brighten in a spot as the (known) contact force grows."""
    rng = np.random.default_rng(seed)
    episodes, rows = [], []
    yy, xx = np.mgrid[0:24, 0:32]
    for e in range(n):
        force = np.clip(np.sin(np.linspace(0, np.pi, length)) * rng.uniform(2, 6), 0, None)
        force[:8] = 0.0  # blank background frames
        frames = rng.integers(90, 110, (length, 24, 32, 3)).astype(np.float32)
        # One contact spot (a fixed indenter): the embedding is a function of the force alone.
        blob = np.exp(-((yy - 12) ** 2 + (xx - 16) ** 2) / 30.0)
        frames += (force[:, None, None] * 20 * blob)[..., None]
        episodes.append(
            Episode(
                images={},
                tactile={"left": np.clip(frames, 0, 255).astype(np.uint8)},
                qpos=np.zeros((length, 2), np.float32),
                gripper_closed=force > 0,
                action=np.zeros((length, 2), np.float32),
            )
        )
        rows += [
            {"episode": f"episode_{e:06d}", "frame": t, "contact_force": float(f)}
            for t, f in enumerate(force)
        ]
    return episodes, rows


@pytest.mark.slow  # ~10 s on the shared CPU
def test_probe_command_reads_labels_and_scores_each_encoder(tmp_path: Path) -> None:
    episodes, rows = _contact_episodes()
    folder = tmp_path / "eps"
    for i, ep in enumerate(episodes):
        write_episode(folder / f"episode_{i:06d}.hdf5", ep)
    write_labels(tmp_path / "labels.csv", rows)
    torch.manual_seed(123)  # not the baseline's seed (--seed 0)
    enc = tz.create_encoder("resnet18", img_size=(16, 16))
    enc.save_pretrained(tmp_path / "enc")
    out = tmp_path / "probe"
    assert (
        main(
            [
                "analyze",
                "probe",
                "--episodes",
                str(folder),
                "--background-frames",
                "8",
                "--labels",
                str(tmp_path / "labels.csv"),
                "--label",
                "contact_force",
                "--encoder",
                f"resnet18={tmp_path / 'enc'}",
                "--random-baseline",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    table = json.loads((out / "probe.json").read_text())  # the table, beside the figure's
    assert len(json.loads((out / "probe_figure.json").read_text())["bars"]) == 2
    assert [r["encoder"] for r in table] == ["resnet18", "resnet18 (random)"]
    # Recomputed by hand: the same embeddings, held-out episodes, the same ridge probe.
    emb = embed_episodes(load_encoder(tmp_path / "enc"), folder, num_background_frames=8)
    labels = read_labels(tmp_path / "labels.csv")
    (expected,) = probe_scores({"x": emb}, labels, ["contact_force"])
    assert table[0]["r2"] == pytest.approx(expected["r2"])
    # The baseline is the same architecture with other (random) weights.
    assert table[1]["r2"] != table[0]["r2"] and table[1]["frames"] == table[0]["frames"] == 150


def test_held_out_mask_matches_a_manual_split() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(40, 3))
    y = x @ np.array([1.0, -2.0, 0.5]) + 0.01 * rng.normal(size=40)
    mask = np.zeros(40, bool)
    mask[:10] = True
    assert linear_probe(x, y, held_out=mask) > 0.99
    with pytest.raises(ValueError, match="held_out: expected a \\(40,\\) bool mask"):
        linear_probe(x, y, held_out=mask[:5])


def test_temporal_similarity_of_a_stacking_encoder(tmp_path: Path) -> None:
    episodes, _ = _contact_episodes(n=1)
    write_episode(tmp_path / "episode_000000.hdf5", episodes[0])
    torch.manual_seed(0)
    enc = tz.create_encoder("sparsh", embed_dim=96, depth=1, num_heads=2, img_size=(64, 48))
    assert enc.input_spec.frame_stride
    temporal = embed_episodes(enc, tmp_path, num_background_frames=8)
    static = embed_episodes(enc, tmp_path, num_background_frames=8, temporal=False)
    result = temporal_similarity(temporal, static)
    cos = np.array(result["series"]["episode_000000/left"])
    stride = enc.input_spec.frame_stride
    # Before the contact (and for the first stride frames) [t, t-s] == [t, t] up to noise;
    # while the force changes the earlier frame differs and the embeddings part.
    assert cos[:stride].min() > 0.9999
    assert cos.min() < cos[:stride].min()
    assert result["mean"] == pytest.approx(cos.mean())


def test_attention_mass_per_step_matches_the_average() -> None:
    policy = tiny_policy()
    batch = tiny_batch(policy, batch=5, generator=torch.Generator().manual_seed(0))
    per_step = attention_mass(policy, batch, per_step=True)
    average = attention_mass(policy, batch)
    assert set(per_step) == set(average)
    for group, values in per_step.items():
        assert len(values) == 5
        assert np.mean(values) == pytest.approx(average[group], abs=1e-6)
    sums = np.sum([v for v in per_step.values()], axis=0)
    assert np.allclose(sums, 1.0, atol=1e-5)


def test_attention_over_an_episode_until_the_grasp() -> None:
    policy = station_policy(("wrist",), action_dim=2, state_dim=2).eval()
    rng = np.random.default_rng(0)
    t = 12
    closed = np.zeros(t, bool)
    closed[9:] = True
    episode = Episode(
        images={"wrist": rng.integers(0, 255, (t, 32, 32, 3), dtype=np.uint8)},
        tactile={
            s: rng.integers(0, 255, (t, 32, 32, 3), dtype=np.uint8)
            for s in policy.obs_encoder.tactile_sensors
        },
        qpos=rng.normal(size=(t, 2)).astype(np.float32),
        gripper_closed=closed,
        action=np.zeros((t, 2), np.float32),
    )
    masses = attention_over_episode(policy, episode, until_grasp=True)
    # 2 background frames, then steps 2..8 until the first closed step.
    assert all(len(v) == 7 for v in masses.values())
    assert "camera.wrist" in masses and any(g.startswith("tactile.") for g in masses)


def test_a_missing_encoder_folder_is_named_as_a_folder(tmp_path: Path) -> None:
    (tmp_path / "sarl_run").mkdir()
    with pytest.raises(FileNotFoundError, match=r"no such folder; .* has 'sarl_run'"):
        load_encoder(tmp_path / "sarl_rum" / "export")
    with pytest.raises(KeyError, match="unknown encoder .sarl_rum."):
        load_encoder("sarl_rum")
