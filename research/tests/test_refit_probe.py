"""research/refit_probe.py: which rows keep their weight in each refit, a re-initialised actor is a fresh one, rows merge."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import pytest
import torch as th
from torch import nn

from research.refit_probe import REFITS, batch_ess, fast_share, merge_row, refit_key, refit_scores, reinitialise
from sb3_demodice.common.losses import self_normalized_weights
from sb3_demodice.common.policies import SquashedGaussianActor


def test_each_refit_keeps_the_weight_its_docstring_says() -> None:
    adv = th.tensor([0.5, -1.0, 2.0, 0.0])
    expert = th.tensor([True, False, True, False])
    kept = th.tensor([True, True, False, False])  # the rows of the episodes the split keeps
    assert th.equal(refit_scores(adv, expert, "eq20", kept), adv)
    assert th.equal(refit_scores(adv, expert, "eq20-std-head", kept), adv)  # the same weights, another actor
    masked = self_normalized_weights(refit_scores(adv, expert, "eq20-expert", kept))
    assert th.equal(masked[~expert], th.zeros(2))  # no weight on non-expert rows
    assert masked[2] / masked[0] == pytest.approx(float(th.exp(th.tensor(1.5))))  # the expert rows' ratio is Eq. 20's
    assert th.equal(self_normalized_weights(refit_scores(adv, expert, "expert", kept)), th.tensor([2.0, 0.0, 2.0, 0.0]))
    assert th.equal(refit_scores(adv, expert, "eq20-sharp", kept), 2 * adv)
    assert th.equal(refit_scores(adv, expert, "eq20-episodes", kept), th.tensor([0.5, -1.0, -th.inf, -th.inf]))
    fast = th.tensor([False, False, True, False])  # Pendulum-v1's fast rows
    assert th.equal(refit_scores(adv, expert, "eq20-episodes+fast", kept, fast), th.tensor([0.5, -1.0, 2.0, -th.inf]))
    assert th.equal(refit_scores(adv, expert, "eq20-episodes+slow", kept, fast), th.tensor([0.5, -1.0, -th.inf, 0.0]))
    three = th.tensor([True, True, True, False])
    even_fast = refit_scores(adv, expert, "eq20-episodes-even-fast", three, fast)
    assert float(th.exp(even_fast[2])) == pytest.approx(float(th.exp(adv[:3]).mean()))  # the kept rows' mean weight
    assert th.equal(even_fast[:2], adv[:2]) and even_fast[3] == -th.inf  # the other kept rows keep Eq. 20's scores
    even_slow = refit_scores(adv, expert, "eq20-episodes-even-slow", kept, fast)
    assert even_slow[0] == even_slow[1] and th.isinf(even_slow[2:]).all()  # the split's two slow rows: one weight
    warm = refit_scores(adv, expert, "eq20-warm-episodes", kept)  # after its warm steps (on adv) the split's rows
    assert th.equal(warm, refit_scores(adv, expert, "eq20-episodes", kept))
    for kind in ("eq20-episodes+fast", "eq20-episodes-even-fast"):
        with pytest.raises(ValueError, match="Pendulum-v1 only"):
            refit_scores(adv, expert, kind, kept)
    for kind in REFITS:  # every kind the command line accepts has its weights
        assert refit_scores(adv, expert, kind, kept, fast).shape == adv.shape
    with pytest.raises(ValueError, match="unknown refit kind"):
        refit_scores(adv, expert, "uniform", kept)


def test_reinitialise_gives_the_same_fresh_actor_whatever_it_learned() -> None:
    actors = [SquashedGaussianActor(3, 2, [8, 8], nn.ReLU, state_dependent_std=False) for _ in range(2)]
    with th.no_grad():  # one of them "trained": every parameter moved, log-std too
        for parameter in actors[0].parameters():
            parameter.add_(1.0)
    for actor in actors:
        reinitialise(actor, seed=3)
    for a, b in zip(actors[0].parameters(), actors[1].parameters(), strict=True):
        assert th.equal(a, b)
    log_std = actors[0].log_std
    assert isinstance(log_std, nn.Parameter) and th.equal(log_std, th.zeros(2))
    other = SquashedGaussianActor(3, 2, [8, 8], nn.ReLU, state_dependent_std=False)
    reinitialise(other, seed=4)
    assert not th.equal(other.mu.weight, actors[0].mu.weight)


def test_merge_row_keeps_the_rows_other_processes_wrote(tmp_path: Path) -> None:
    out = tmp_path / "refit.json"
    merge_row(out, "a", {"saved": 1})
    merge_row(out, "b", {"saved": 2})
    merge_row(out, "a", {"saved": 3})  # a row is replaced whole, the others stay
    assert json.loads(out.read_text()) == {"a": {"saved": 3}, "b": {"saved": 2}}


def test_a_refit_of_another_width_or_step_size_is_stored_apart() -> None:
    assert refit_key("eq20") == "eq20"  # the run's actor: the names earlier rows were stored under
    assert refit_key("eq20", [64, 64]) == "eq20@net_arch=[64, 64]"
    assert refit_key("eq20", None, 3e-5) == "eq20@lr=3e-05"
    assert refit_key("eq20", [64, 64], 3e-5) == "eq20@net_arch=[64, 64]@lr=3e-05"


def test_batch_ess_counts_the_rows_a_batch_rests_on() -> None:
    model = cast(Any, SimpleNamespace(batch_size=8))
    even = batch_ess(model, th.zeros(100), batches=20)
    assert even == {"ess_share": 1.0, "ess_share_p10": 1.0, "top_row_share": 0.125}  # equal weights: every row counts
    peaked = batch_ess(model, th.tensor([50.0] + [0.0] * 3), batches=200)  # one row of four outweighs the rest
    assert peaked["ess_share"] < 0.5 and peaked["top_row_share"] > 0.5
    wide = cast(Any, SimpleNamespace(batch_size=64))  # half the rows weightless; 64 rows: no batch without a weighted one
    masked = batch_ess(wide, th.tensor([0.0, -th.inf] * 50), batches=200)
    assert 0.4 < masked["ess_share"] < 0.6
    # a weightless half and a weighted half, a tenth of the latter fast
    scores = th.where(th.arange(100) % 2 == 0, th.where(th.arange(100) % 20 == 0, 2.0, 0.0), -th.inf)
    share = fast_share(wide, scores, th.arange(100) % 20 == 0, batches=200)
    assert 0.08 < share["rows"] < 0.12 and share["weight"] > 0.3  # e^2 = 7.4 times a slow row's weight: 45%
    assert fast_share(wide, scores, th.zeros(100, dtype=th.bool), batches=5) == {"weight": 0.0, "rows": 0.0}
