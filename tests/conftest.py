import sys
from pathlib import Path

# Test helpers (tests/scenes.py) import as plain modules.
sys.path.insert(0, str(Path(__file__).parent))


import pytest  # noqa: E402

SMALL = (64, 192)  # H, W of the small annotated dataset the insta_dm tests train on
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def synth(request, tmp_path_factory) -> Path:
    """The test module's ``vis-annotate synth`` folder, made from its ``SYNTH`` settings (the
    keyword arguments of :func:`vis_annotate.synth.generate`: preset, sequences, frames, height,
    width, seed): each module picks the scenes its tests need, and the folder is made once for it."""
    from vis_annotate.synth import generate

    root = tmp_path_factory.mktemp("synth")
    generate(root, **request.module.SYNTH)
    return root


@pytest.fixture(scope="session")
def small_vis_dataset(tmp_path_factory) -> Path:
    """Three short synthetic videos at 64x192 annotated by vis-annotate (imported detections, DIS)."""
    from vis_annotate.config import resolve_config
    from vis_annotate.run.runner import run
    from vis_annotate.synth import generate

    synth = tmp_path_factory.mktemp("synth")
    generate(synth, preset="clean", sequences=3, frames=8, height=SMALL[0], width=SMALL[1], seed=5)
    out = tmp_path_factory.mktemp("vis")
    cfg = resolve_config("folder", synth / "input", out, detections=str(synth / "detections.json"))
    summary = run(cfg, progress=False)
    assert summary.failed == [] and summary.merged
    return out


@pytest.fixture(scope="session")
def small_checkpoint(small_vis_dataset, tmp_path_factory) -> Path:
    """A model trained for two steps on :func:`small_vis_dataset`."""
    from insta_dm.train import TrainConfig, train

    cfg = TrainConfig(
        data=str(small_vis_dataset), output=str(tmp_path_factory.mktemp("run")), epochs=1, epoch_size=2,
        batch_size=1, height=SMALL[0], width=SMALL[1], workers=0, val_batches=0,
    )  # fmt: skip
    return train(cfg, progress=False).checkpoint


@pytest.fixture(scope="session")
def driving_vis_dataset(tmp_path_factory) -> Path:
    """Two short 3D driving scenes with true depth (64x192), annotated by vis-annotate."""
    from vis_annotate.config import resolve_config
    from vis_annotate.run.runner import run
    from vis_annotate.synth import generate

    synth = tmp_path_factory.mktemp("drive")
    generate(synth, preset="driving", sequences=3, frames=8, height=SMALL[0], width=SMALL[1], seed=11)
    out = synth / "vis"
    cfg = resolve_config("folder", synth / "input", out, detections=str(synth / "detections.json"))
    summary = run(cfg, progress=False)
    assert summary.failed == [] and summary.merged
    return out
