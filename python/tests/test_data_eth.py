"""The Python data side on the real ETH/UCY data (CTest: python_data_eth; skipped without it).

- window counts of the eth fold (train 30307, val 5422, test 364: docs/scene.md);
- data_scale (RMS of the training displacements) equals the one `dice train` stored in
  assets/models/tiny-eth.safetensors, to the last bit;
- the stage-1 validation loss of tiny-eth recomputed with dice_torch.train's pieces equals the
  one `dice train` logged;
- a `dice predict --data … --fold eth --split test` trace of the ETH model is reproduced
  (the split read in Python builds the same sample; C, ε̂, scores, selection, metrics).
"""
import json
import math
import os

import pytest

torch = pytest.importorskip("torch")

from checks import run  # noqa: E402

from dice_torch import data, train  # noqa: E402
from dice_torch.diffusion import Schedule, hash_key  # noqa: E402
from dice_torch.parity import check_trace  # noqa: E402
from dice_torch.weights import load_model  # noqa: E402

EXPECTED_WINDOWS = {"train": 30307, "val": 5422, "test": 364}


@pytest.fixture(scope="module")
def splits(eth_data):
    return {split: data.load_split(eth_data, "eth", split) for split in EXPECTED_WINDOWS}


@pytest.fixture(scope="module")
def tiny_eth(source_dir):
    return load_model(os.path.join(source_dir, "assets", "models", "tiny-eth.safetensors"))


def train_args(root):
    class Args:  # what train.load_agents reads of the command line
        scene, data, fold = None, root, "eth"
    return Args


@pytest.mark.parametrize("split", list(EXPECTED_WINDOWS))
def test_eth_fold_has_the_window_counts_of_docs_scene_md(splits, split):
    n = len(data.enumerate_windows(splits[split]))
    print(f"eth {split}: {n} windows (expected {EXPECTED_WINDOWS[split]})")
    assert n == EXPECTED_WINDOWS[split]


def test_data_scale_equals_the_one_dice_train_stored_to_the_last_bit(eth_data, tiny_eth):
    inputs = train.load_agents(train_args(eth_data), "train", tiny_eth.config, 0)
    scale = train.rms_displacement(inputs)
    print(f"data_scale {scale!r}, stored by dice train {tiny_eth.config.data_scale!r}")
    assert scale == tiny_eth.config.data_scale


def test_tiny_eth_validation_loss_equals_the_one_dice_train_logged(eth_data, tiny_eth):
    # tiny-eth's encoder and denoiser are the final stage-1 tensors; recomputed with
    # dice_torch.train's pieces: the val windows spread to 500, y scaling, the C++ draws of η
    # and ε, q_sample, the batched encoder + denoiser, batches of 32.
    val = train.load_agents(train_args(eth_data), "val", tiny_eth.config, 500)
    c = tiny_eth.config
    y0 = torch.from_numpy(train.y0_model_units(val, c))
    schedule = Schedule.of(c)
    sqrt_ab = torch.tensor([math.sqrt(a) for a in schedule.alpha_bar], dtype=torch.float64)
    sqrt_1m_ab = torch.tensor([math.sqrt(1 - a) for a in schedule.alpha_bar], dtype=torch.float64)
    draws = train.DiceDraws(hash_key(1, train.VAL_SALT, 0))  # tiny-eth was trained with seed 1
    stage1 = train._Stage1(tiny_eth).eval()
    total = 0.0
    with torch.no_grad():
        for first in range(0, len(val), 32):
            idx = list(range(first, min(first + 32, len(val))))
            eta, eps = draws.take(len(idx), c)
            y_eta = train.q_sample(y0[idx], eps, eta, sqrt_ab, sqrt_1m_ab)
            eps_hat = stage1(data.collate([val[i] for i in idx], c.data_scale), y_eta, eta)
            total += float(((eps_hat - eps) ** 2).sum())
    val_loss = total / (len(val) * c.T_f * 2)
    logged = 0.12135513016923788  # assets/models/logs/tiny-eth.stage1.log.jsonl, last epoch
    print(f"tiny-eth stage-1 validation loss {val_loss!r}, dice train logged {logged!r}")
    assert abs(val_loss - logged) <= 1e-6 * logged


def test_eth_test_window_trace_of_dice_predict_is_reproduced(dice, eth_data, source_dir, splits,
                                                             work):
    model = os.path.join(source_dir, "assets", "models", "eth.safetensors")
    trace_path = os.path.join(work, "eth_test_40.json")
    code, out = run([dice, "predict", "--model", model, "--data", eth_data, "--fold", "eth",
                     "--split", "test", "--index", "40", "--samples", "20", "--steps", "10",
                     "--k", "5", "--omega", "0.5", "--json", trace_path])
    assert code == 0, out
    with open(trace_path) as f:
        trace = json.load(f)
    check_trace(load_model(model), trace, index=40, scenes=splits["test"])
