"""Weights from local files: every way a file can be wrong is one line naming it; files are hashed once."""

from __future__ import annotations

import hashlib

import pytest
import torch
from torchvision.models.optical_flow import Raft_Small_Weights, raft_small

from vis_annotate import weights
from vis_annotate.models.weights import cached_weights_path, file_record, load_weights, weights_path


@pytest.fixture(scope="module")
def state_file(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("w") / "raft_small.pth"
    torch.save(raft_small(weights=None).state_dict(), path)
    return path


def load(path):
    return load_weights(raft_small(weights=None), path, what="RAFT raft_small")


def one_line(error: pytest.ExceptionInfo, *fragments: str) -> None:
    message = str(error.value)
    assert "\n" not in message and "\x1b" not in message, message
    for fragment in fragments:
        assert fragment in message, message


def test_a_state_dict_loads(state_file):
    net = load(state_file)
    expected = torch.load(state_file, weights_only=True)
    assert all(torch.equal(net.state_dict()[k], v) for k, v in expected.items())


def test_a_truncated_file(state_file, tmp_path):
    broken = tmp_path / "truncated.pth"
    broken.write_bytes(state_file.read_bytes()[: state_file.stat().st_size // 2])
    with pytest.raises(ValueError) as e:
        load(broken)
    one_line(e, str(broken), "not a RAFT raft_small state_dict torch can load safely", "torch.save(")


def test_a_pickled_module_is_refused_without_unpickling_it(tmp_path):
    path = tmp_path / "module.pth"
    torch.save(torch.nn.Linear(2, 2), path)
    with pytest.raises(ValueError) as e:
        load(path)
    one_line(e, str(path), "pickles objects other than tensors")


def test_another_models_weights_say_what_does_not_match(tmp_path):
    from torchvision.models.optical_flow import raft_large

    path = tmp_path / "raft_large.pth"
    torch.save(raft_large(weights=None).state_dict(), path)
    with pytest.raises(ValueError) as e:
        load(path)
    one_line(e, str(path), "not the weights of this RAFT raft_small model", "entries missing", "of other shapes")


def test_a_training_checkpoint_around_the_state_dict(state_file, tmp_path):
    path = tmp_path / "checkpoint.pth"
    torch.save({"model": torch.load(state_file, weights_only=True), "epoch": 3}, path)
    with pytest.raises(ValueError) as e:
        load(path)
    one_line(e, str(path), "expected a RAFT raft_small state_dict", "['epoch', 'model']")


def test_a_missing_file_says_where_to_put_it(tmp_path, monkeypatch):
    with pytest.raises(FileNotFoundError, match="RAFT weights file .*nope.pth does not exist"):
        weights_path(tmp_path / "nope.pth", None, what="RAFT", option="--raft-weights")
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    entry = Raft_Small_Weights.C_T_V2
    with pytest.raises(FileNotFoundError) as e:
        weights_path(None, entry, what="RAFT", option="--raft-weights")
    one_line(e, str(cached_weights_path(entry).parent), "raft_small_C_T_V2-01064c6d.pth", "--raft-weights FILE")


def test_file_record_hashes_each_file_once_per_process(state_file, monkeypatch):
    sha = hashlib.sha256(state_file.read_bytes()).hexdigest()
    weights._sha256.cache_clear()
    opened = []
    real_open = open
    monkeypatch.setattr("builtins.open", lambda path, *a, **k: opened.append(path) or real_open(path, *a, **k))
    assert file_record(state_file) == {"file": "raft_small.pth", "sha256": sha[:12]}
    assert file_record(state_file) == file_record(str(state_file))
    assert opened == [str(state_file.resolve())]


def test_a_cached_file_must_match_the_hash_in_its_name(state_file, tmp_path, monkeypatch):
    # A random raft_small under the name of torchvision's C_T_V2 file: it loads, but it is not that file.
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    cached = cached_weights_path(Raft_Small_Weights.C_T_V2)
    cached.parent.mkdir(parents=True)
    cached.write_bytes(state_file.read_bytes())
    load(weights_path(None, Raft_Small_Weights.C_T_V2, what="RAFT", option="--raft-weights"))
    with pytest.raises(ValueError) as e:
        file_record(cached, cached=True)
    one_line(e, str(cached), "its name says 01064c6d", "copy the original file there again")
    # The same file under a name of the user's is recorded as it is.
    own = tmp_path / "run-20261215.pth"  # a date, in hex digits
    own.write_bytes(state_file.read_bytes())
    assert file_record(own)["file"] == "run-20261215.pth"


def test_weights_of_the_other_model_name_it_and_its_flag(tmp_path):
    from vis_annotate.flow import build_flow

    path = tmp_path / "raft_large.pth"
    torch.manual_seed(0)
    from torchvision.models.optical_flow import raft_large

    torch.save(raft_large(weights=None).state_dict(), path)
    with pytest.raises(ValueError) as e:
        build_flow("raft", weights=str(path), model="raft_small", device="cpu")
    one_line(e, str(path), "not the weights of this RAFT raft_small model", "RAFT raft_large: pass --raft-model raft_large")


@pytest.mark.slow
def test_maskrcnn_v1_weights_without_the_flag_get_the_hint(tmp_path):
    from model_weights import save_maskrcnn

    from vis_annotate.models.segment import build_segmenter

    path = save_maskrcnn(tmp_path / "v1.pth", model="v1")
    with pytest.raises(ValueError) as e:
        build_segmenter("maskrcnn", weights=str(path), model="v2", device="cpu")
    one_line(e, "Mask R-CNN v1: pass --segmenter-model v1")


def test_every_missing_weights_file_is_named_before_any_model_is_built(tmp_path, monkeypatch):
    from vis_annotate import stages
    from vis_annotate.config import resolve_config

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    (tmp_path / "in" / "seq").mkdir(parents=True)
    cfg = resolve_config("video", tmp_path / "in", tmp_path / "out")
    assert cfg.segmenter == "maskrcnn" and cfg.flow == "raft"
    built = []
    monkeypatch.setattr(stages, "_build_segmenter", lambda cfg: built.append("segment"))
    monkeypatch.setattr(stages, "_build_flow", lambda cfg: built.append("flow"))
    with pytest.raises(FileNotFoundError) as e:
        stages.check_setup(cfg, [])
    one_line(e, "maskrcnn_resnet50_fpn_v2_coco", "raft_large", "--segmenter-weights", "--raft-weights")
    assert built == []
