"""The training loop of a window model, its evaluation, and the run's reproducibility controls.

:func:`fit_window_model` trains a TCN/CNN/LSTM on a :class:`WindowSet` with
cross-entropy (optionally class-weighted). Each epoch is one random phase of
the training stride, shuffled, both drawn from a seeded numpy generator; a
tqdm bar shows the running loss and accuracy; validation follows every epoch.
The learning rate is multiplied by ``lr_factor`` after ``lr_patience``
epochs without a new best validation loss (``ReduceLROnPlateau``).
Early stopping on the validation loss: training stops after ``patience``
epochs without a new best, or when the wall-clock deadline passes (checked
between batches; the clock is injected; an epoch cut short is dropped unless
it is the first), and the best epoch's weights are restored. :func:`seeded`
fixes torch's randomness, deterministic algorithms and the thread count for
the duration of a run and restores them afterwards.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from pluto.export.windows import WindowSet

if TYPE_CHECKING:  # torch is the 'train' extra: imported inside the functions that need it
    import torch
    from torch import Tensor, nn

    from pluto.export.models import WindowModel

Clock = Callable[[], float]


@contextlib.contextmanager
def seeded(seed: int, threads: int) -> Iterator[None]:
    """Seed torch, use deterministic algorithms and ``threads`` intra-op threads; restore after."""
    import torch

    old_threads = torch.get_num_threads()
    old_det = torch.are_deterministic_algorithms_enabled()
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.set_num_threads(old_threads)
        torch.use_deterministic_algorithms(old_det)


def class_weights(counts: tuple[int, int], mode: str, threshold: float) -> list[float] | None:
    """Cross-entropy class weights, or ``None`` for unweighted.

    ``mode`` ``"none"``: unweighted; ``"balanced"``: ``w_c = N / (2·N_c)``;
    ``"auto"``: balanced only if the minority class's share is below ``threshold``.
    """
    total = sum(counts)
    if mode == "none" or total == 0 or min(counts) == 0:
        return None
    if mode == "auto" and min(counts) / total >= threshold:
        return None
    return [total / (2.0 * c) for c in counts]


def predict_logits(model: WindowModel, data: WindowSet, idx: NDArray[np.int64] | None = None,
                   batch_size: int = 1024) -> NDArray[np.float32]:
    """Logits ``[len(idx), 2]`` of windows ``idx`` of ``data`` (default all; eval mode, no grad)."""
    import torch

    model.eval()
    idx = np.arange(len(data)) if idx is None else idx
    out = np.empty((len(idx), 2), np.float32)
    with torch.no_grad():
        for lo in range(0, len(idx), batch_size):
            part = idx[lo:lo + batch_size]
            out[lo:lo + len(part)] = model.last_logits(
                torch.from_numpy(data.x(part)))[:, 0].numpy()
    return out


def loss_and_accuracy(logits: NDArray[np.float32], labels: NDArray[np.int64],
                      weights: list[float] | None = None) -> tuple[float, float]:
    """Mean (weighted) cross-entropy and accuracy of ``logits [N, 2]`` vs ``labels [N]``."""
    import torch
    import torch.nn.functional as F

    if len(labels) == 0:
        return float("nan"), float("nan")
    w = None if weights is None else torch.tensor(weights)
    loss = F.cross_entropy(torch.from_numpy(logits), torch.from_numpy(labels), weight=w)
    return float(loss), float((logits.argmax(1) == labels).mean())


@dataclass(frozen=True)
class FitSettings:
    """Loop settings of one stage (see ``TrainSettings`` for the documented defaults)."""

    epochs: int
    stride: int
    batch_size: int
    patience: int
    lr_patience: int
    lr_factor: float
    seed: int
    progress: bool


@dataclass
class FitOutcome:
    """Per-epoch rows, the best epoch (1-based) and why training stopped."""

    rows: list[dict[str, object]]
    best_epoch: int
    stopped_by: str  # "epochs", "early_stopping" or "time_budget"


def _state_copy(model: nn.Module) -> dict[str, Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def fit_window_model(model: WindowModel, optimizer: torch.optim.Optimizer, train: WindowSet,
                     val: WindowSet, fit: FitSettings, weights: list[float] | None,
                     stage: str, clock: Clock, deadline: float) -> FitOutcome:
    """Train ``model`` in place; on return it holds the best epoch's weights.

    ``deadline`` is a ``clock()`` value after which no further batch starts.
    """
    import torch
    import torch.nn.functional as F
    from tqdm import tqdm

    rng = np.random.default_rng(fit.seed)
    w = None if weights is None else torch.tensor(weights)
    schedule = torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimizer, factor=fit.lr_factor, patience=fit.lr_patience)
    rows: list[dict[str, object]] = []
    best_loss, best_epoch, best_state = float("inf"), 0, _state_copy(model)
    stopped_by, stale = "epochs", 0
    for epoch in range(1, fit.epochs + 1):
        start = clock()
        model.train()
        order = rng.permutation(train.phase(fit.stride, int(rng.integers(fit.stride))))
        n_batches = (len(order) + fit.batch_size - 1) // fit.batch_size
        sum_loss, sum_correct, seen = 0.0, 0, 0
        bar = tqdm(total=n_batches, desc=f"{stage} epoch {epoch}/{fit.epochs}",
                   disable=not fit.progress, leave=False, unit="batch")
        for b in range(n_batches):
            if (epoch > 1 or b > 0) and clock() >= deadline:  # at least one batch
                stopped_by = "time_budget"
                break
            idx = order[b * fit.batch_size:(b + 1) * fit.batch_size]
            x = torch.from_numpy(train.x(idx))
            y = torch.from_numpy(train.y(idx))
            logits = model.last_logits(x)[:, 0]
            loss = F.cross_entropy(logits, y, weight=w)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            optimizer.step()
            sum_loss += loss.item() * len(idx)
            sum_correct += int((logits.argmax(1) == y).sum())
            seen += len(idx)
            bar.update(1)
            if b % 10 == 0:
                bar.set_postfix(loss=f"{sum_loss / seen:.4f}", acc=f"{sum_correct / seen:.3f}")
        bar.close()
        if stopped_by == "time_budget" and rows:
            break  # drop the partial epoch: the result stays that of whole epochs (reproducible)
        val_loss, val_acc = loss_and_accuracy(predict_logits(model, val), val.labels, weights)
        rows.append({"stage": stage, "epoch": epoch, "train_loss": sum_loss / seen,
                     "train_accuracy": sum_correct / seen, "val_loss": val_loss,
                     "val_accuracy": val_acc, "lr": optimizer.param_groups[0]["lr"],
                     "seconds": clock() - start})
        if fit.progress:
            tqdm.write(f"{stage} epoch {epoch}: train loss {sum_loss / seen:.4f} "
                       f"acc {sum_correct / seen:.3f} | val loss {val_loss:.4f} acc {val_acc:.3f}")
        schedule.step(val_loss)
        if val_loss < best_loss:
            best_loss, best_epoch, best_state, stale = val_loss, epoch, _state_copy(model), 0
        else:
            stale += 1
        if stopped_by == "time_budget":
            break
        if stale >= fit.patience:
            stopped_by = "early_stopping"
            break
    model.load_state_dict(best_state)
    model.eval()
    return FitOutcome(rows, best_epoch, stopped_by)
