"""Optimisers and learning-rate schedules of the training configs (``optim`` and
``schedule`` blocks, :mod:`training.config`).

Optimisers (``optim.kind``):
- ``adamw``: torch's AdamW (decoupled weight decay; Query6DoF's recipe).
- ``adam``: torch's Adam (weight decay as an L2 term, as SGPA's code).
- ``ranger``: RAdam (Liu et al., ICLR 2020; torch's) wrapped in Lookahead (Zhang et al.,
  NeurIPS 2019) with ``k`` = 6 and ``alpha`` = 0.5, the pairing of Wright's Ranger that
  HS-Pose and LA-Net train with. Ranger's gradient centralisation is not applied.

Lookahead is written here (:class:`Lookahead`) because torch has none and the packages that
have one are unmaintained; it is a few lines, and written as a torch ``Optimizer`` it works
with torch's LR schedulers and its slow weights travel in ``state_dict`` (so a resumed run
continues bit-exactly).

Schedules (``schedule.kind``), a factor of ``optim.lr`` per optimiser step, each after an
optional linear warm-up of ``warmup_steps`` (factor ``(step + 1) / warmup_steps``):
- ``cosine``: cosine from 1 to ``min_lr_ratio`` over the steps after the warm-up;
- ``constant``: 1;
- ``step``: ``factors[i]`` from the first step after ``milestone_steps[i]`` optimiser steps (or
  ``milestones[i]`` epochs) are done (the factors are of the base LR, not cumulative; SGPA:
  milestone_steps [40000, 80000], factors [0.6, 0.3]: x0.6 in its 6th to 10th epoch of 8,000
  iterations, x0.3 from the 11th);
- ``flat_anneal``: warm-up, flat at 1, then cosine to ``min_lr_ratio`` from the fraction
  ``anneal_start`` of all steps (HS-Pose's flat-and-anneal, anneal point 0.72);
- ``onecycle``: torch's OneCycleLR over the whole run (no warm-up of its own).
"""
from __future__ import annotations

import math

import torch
from torch.optim import Optimizer


class Lookahead(Optimizer):
    """Lookahead around an inner optimiser: every ``k`` inner steps the slow weights move
    ``alpha`` of the way to the fast ones and the fast weights are reset to them.

    It shares the inner optimiser's ``param_groups`` (the same dicts), so an LR schedule
    set on the wrapper changes the inner optimiser's rates. Slow weights start as the
    parameters before the first step (Zhang et al.'s phi_0 = theta_0).
    """

    def __init__(self, inner: Optimizer, k: int = 6, alpha: float = 0.5):
        if k < 1 or not 0.0 < alpha <= 1.0:
            raise ValueError(f"Lookahead needs k >= 1 and 0 < alpha <= 1, got k={k}, alpha={alpha}")
        self.inner, self.k, self.alpha = inner, int(k), float(alpha)
        self.inner_steps = 0
        super().__init__(inner.param_groups, {})  # the same group dicts: see the docstring

    @torch.no_grad()
    def step(self, closure=None):
        for group in self.param_groups:
            for p in group["params"]:
                if "slow" not in self.state[p]:
                    self.state[p]["slow"] = p.detach().clone()
        loss = self.inner.step(closure)
        self.inner_steps += 1
        if self.inner_steps % self.k == 0:
            for group in self.param_groups:
                for p in group["params"]:
                    slow = self.state[p]["slow"]
                    slow.add_(p.detach() - slow, alpha=self.alpha)
                    p.copy_(slow)
        return loss

    def zero_grad(self, set_to_none: bool = True) -> None:
        self.inner.zero_grad(set_to_none=set_to_none)

    def state_dict(self) -> dict:
        return {"inner": self.inner.state_dict(), "lookahead": super().state_dict(), "inner_steps": self.inner_steps}

    def load_state_dict(self, state_dict: dict) -> None:
        self.inner.load_state_dict(state_dict["inner"])
        super().load_state_dict(state_dict["lookahead"])
        self.param_groups = self.inner.param_groups  # loading made new group dicts: share again
        self.inner_steps = int(state_dict["inner_steps"])


def make_optimizer(params, optim_cfg) -> Optimizer:
    """The optimiser of an ``optim`` block (training.config.OptimConfig)."""
    o = optim_cfg
    params = list(params)
    if o.kind == "adamw":
        return torch.optim.AdamW(params, lr=o.lr, weight_decay=o.weight_decay, betas=o.betas, eps=o.eps)
    if o.kind == "adam":
        return torch.optim.Adam(params, lr=o.lr, weight_decay=o.weight_decay, betas=o.betas, eps=o.eps)
    if o.kind == "ranger":
        inner = torch.optim.RAdam(params, lr=o.lr, weight_decay=o.weight_decay, betas=o.betas, eps=o.eps)
        return Lookahead(inner, k=o.lookahead_k, alpha=o.lookahead_alpha)
    raise ValueError(f"optim.kind: unknown optimiser {o.kind!r}; expected adamw, adam or ranger")


def lr_factor(schedule_cfg, step: int, total_steps: int, steps_per_epoch: int) -> float:
    """The factor of the base LR at optimiser step ``step`` (0-based) of ``total_steps``
    (see the module docstring; not for ``onecycle``)."""
    s = schedule_cfg
    if step < s.warmup_steps:
        return (step + 1) / s.warmup_steps
    if s.kind == "constant":
        return 1.0
    if s.kind == "step":
        done = step if s.milestone_steps else step // max(1, steps_per_epoch)
        factor = 1.0
        for milestone, f in zip(s.milestone_steps or s.milestones, s.factors):
            if done >= milestone:
                factor = f
        return factor
    if s.kind == "cosine":
        start = s.warmup_steps
    elif s.kind == "flat_anneal":
        start = max(s.warmup_steps, int(s.anneal_start * total_steps))
        if step < start:
            return 1.0
    else:
        raise ValueError(f"schedule.kind: no per-step factor for {s.kind!r}")
    progress = min(1.0, (step - start) / max(1, total_steps - start))
    return s.min_lr_ratio + (1 - s.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


def make_scheduler(opt: Optimizer, schedule_cfg, base_lr: float, total_steps: int, steps_per_epoch: int):
    """Per-step LR scheduler of a ``schedule`` block (training.config.ScheduleConfig)."""
    if schedule_cfg.kind == "onecycle":
        return torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=base_lr, total_steps=max(total_steps, 2))
    return torch.optim.lr_scheduler.LambdaLR(
        opt, lambda step: lr_factor(schedule_cfg, step, total_steps, steps_per_epoch))
