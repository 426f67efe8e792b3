"""The method: networks (`networks`), MAA2C and its A2C loss (`maa2c`), MATE and its loss (`mate`),
the rollout buffer (`buffer`), acting (`rollout`), embedding diagnostics (`diagnostics`). The
training loop that drives them is :mod:`mate.training`."""
