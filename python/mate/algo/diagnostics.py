"""Does the task embedding carry task information? Two diagnostics (docs/training.md,
"Embedding diagnostics"):

- **KL per latent dimension and active units**, from every MATE update: a dimension whose
  posterior never leaves the prior (KL ≈ 0) carries nothing. A unit is *active* when the variance
  of its posterior mean across the batch exceeds 0.01 (Burda et al., 2016).
- **Linear probe of the task variant**: on tasks with several variants (layouts), a multinomial
  logistic regression predicts the episode's variant from one agent's embedding `[μ, log σ²]`,
  fitted on half of the probe episodes and scored on the other half (held-out episodes). Chance is
  the held-out share of the most frequent fitted class.

The probe is fitted with `torch.optim.LBFGS` on the standardised embeddings (an L2-penalised
softmax regression, the same model as scikit-learn's `LogisticRegression`), so that training does
not depend on the analysis extras.
"""

from __future__ import annotations

import numpy as np
import torch

ACTIVE_UNIT_THRESHOLD = 0.01


def kl_diagnostics(metrics: dict[str, torch.Tensor]) -> dict[str, float]:
    """`mate/kl_dim_<j>` and `mate/active_units` from a MATE update's metrics (empty if absent)."""
    if "mate/kl_per_dim" not in metrics:
        return {}
    out = {f"mate/kl_dim_{j}": float(v) for j, v in enumerate(metrics["mate/kl_per_dim"].tolist())}
    active = (metrics["mate/mu_variance"] > ACTIVE_UNIT_THRESHOLD).sum(-1).to(torch.float32)  # per encoder
    out["mate/active_units"] = float(active.mean())
    return out


def fit_probe(
    x: torch.Tensor, y: torch.Tensor, n_classes: int, l2: float = 1e-3, iters: int = 100
) -> tuple[torch.nn.Linear, torch.Tensor, torch.Tensor]:
    """Multinomial logistic regression on standardised `x  # (S, F)`, labels `y  # (S,)`.
    Returns the linear layer and the standardisation's mean and scale."""
    x = x.to(torch.float64)
    mean, scale = x.mean(0), x.std(0, unbiased=False).clamp_min(1e-6)
    xs = (x - mean) / scale
    layer = torch.nn.Linear(x.shape[1], n_classes, dtype=torch.float64)
    torch.nn.init.zeros_(layer.weight)
    torch.nn.init.zeros_(layer.bias)
    opt = torch.optim.LBFGS(layer.parameters(), max_iter=iters, line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(layer(xs), y) + l2 * layer.weight.pow(2).sum()
        loss.backward()
        return loss

    with torch.enable_grad():
        opt.step(closure)
    return layer, mean, scale


def variant_probe(embeddings: np.ndarray, variants: np.ndarray, episode: np.ndarray, n_variants: int) -> dict[str, float]:
    """Held-out accuracy of predicting the variant from one agent's embedding.

    embeddings  # (S, 2d) one row per acting step; variants  # (S,) the episode's variant;
    episode  # (S,) the episode's index: even episodes fit the probe, odd ones score it.
    Returns `accuracy`, `chance` and the sample counts; empty when either half is empty.
    """
    fit, test = episode % 2 == 0, episode % 2 == 1
    if not fit.any() or not test.any():
        return {}
    x = torch.from_numpy(np.asarray(embeddings, dtype=np.float64))
    y = torch.from_numpy(np.asarray(variants, dtype=np.int64))
    layer, mean, scale = fit_probe(x[fit], y[fit], n_variants)
    with torch.no_grad():
        pred = layer((x[test] - mean) / scale).argmax(-1)
    majority = int(torch.bincount(y[fit], minlength=n_variants).argmax())
    return {
        "accuracy": float((pred == y[test]).to(torch.float64).mean()),
        "chance": float((y[test] == majority).to(torch.float64).mean()),
        "fit_steps": float(fit.sum()),
        "test_steps": float(test.sum()),
    }
