"""PPO with CAPS action-smoothness regularisation (``TrainConfig.smooth_temporal`` / ``smooth_spatial``).

Mysore et al., "Regularizing Action Policies for Smooth Control with Reinforcement
Learning" (ICRA 2021): add to PPO's loss

    lambda_T * E ||mu(s_t) - mu(s_{t+1})||   (temporal: consecutive steps of one episode)
  + lambda_S * E ||mu(s_t) - mu(s~_t)||      (spatial: s~ = s + sigma * N(0, I))

where ``mu`` is the policy's deterministic (mean) action and ``s`` the observation the
policy saw (normalised by VecNormalize when ``norm_obs``). Why here: a reward penalty on
rotor chatter (``chatter_penalty``) charges the *flown* command, which includes PPO's own
exploration noise, amplified by the reference controller's command filter in the residual
modes (train/README.md, rounds 7-10); PPO then escapes by saturating its action, or the
penalty's signal about the mean's roughness drowns in that noise. CAPS acts on the mean
directly, by gradient, and leaves exploration untouched.

A third, optional term (not in CAPS) pulls the mean action itself toward zero:

  + lambda_M * E ||mu(s_t)||                 (``mean_action_penalty``)

For a residual policy ``mu = 0`` is the reference controller, so this is "correct only where
it pays". Why on the mean and not in the reward: ``residual_penalty`` charges the sampled
action, whose size is dominated by the exploration noise, so a small steady bias of the mean
(a few hundredths of an action unit, millimetres of offset under AGDI's position loop) costs
almost nothing there. The norm is not squared: its gradient does not vanish near zero, so a
bias the advantage does not pay for is driven out rather than merely shrunk.

:meth:`SmoothPPO.train` is PPO's clipped-surrogate update (the same minibatches, loss and
clipping as stable-baselines3's ``PPO.train``: with every weight 0 it is that update bit for
bit, ``tests/test_smooth_ppo.py``) with the terms added. ``make_model`` uses this class
only when a weight is > 0, so runs without smoothing train with SB3's PPO itself.

``smooth_samples`` (``TrainConfig.smooth_samples``) is the faster form of the same terms:
they are taken on the first ``smooth_samples`` samples of each minibatch (a uniform subset:
the minibatch is a random permutation's slice, so no extra draw), ``mu(s_t)`` is the mean
the PPO loss already computed, and ``mu(s_t+1)`` and ``mu(s~_t)`` come from one forward
pass. The estimate of each expectation stays unbiased; of a smoothed update's five policy
forwards per sample, the full-size ones drop to the two PPO itself needs (``python -m
quad_gym.train.ppo_throughput --smooth 3 --smooth-samples 1024``). ``None`` keeps the
original computation, so recipes trained with it give their weights bit for bit.
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.utils import explained_variance
from torch.nn import functional as F

__all__ = ["SmoothPPO", "evaluate_with_mean", "mean_actions", "next_step_index"]


def mean_actions(policy, obs: th.Tensor) -> th.Tensor:
    """The policy's deterministic action before clipping (the Gaussian's mean), with gradient."""
    return policy.get_distribution(obs).distribution.mean


def next_step_index(episode_starts: np.ndarray) -> np.ndarray:
    """For a rollout buffer flattened env-major (SB3's ``swap_and_flatten``: flat index
    ``e * n_steps + t``), each sample's successor in the same episode (flat index + 1), or -1
    where there is none: the rollout's last step, or the next step starts a new episode."""
    n_steps, n_envs = episode_starts.shape
    has_next = np.zeros((n_steps, n_envs), dtype=bool)
    has_next[:-1] = episode_starts[1:] == 0
    flat = has_next.T.reshape(-1)  # env-major, like swap_and_flatten
    return np.where(flat, np.arange(flat.size) + 1, -1)


class SmoothPPO(PPO):
    """stable-baselines3 PPO plus the CAPS terms (module docstring); weights per action unit."""

    def __init__(self, *args, smooth_temporal: float = 0.0, smooth_spatial: float = 0.0,
                 smooth_sigma: float = 0.05, mean_action_penalty: float = 0.0,
                 smooth_samples: int | None = None, **kwargs):
        self.smooth_temporal = float(smooth_temporal)
        self.smooth_spatial = float(smooth_spatial)
        self.smooth_sigma = float(smooth_sigma)
        self.mean_action_penalty = float(mean_action_penalty)
        self.smooth_samples = None if smooth_samples is None else int(smooth_samples)
        super().__init__(*args, **kwargs)

    def train(self) -> None:
        """One PPO update on the rollout buffer, with the smoothness terms in the loss."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)
        clip_range_vf = None if self.clip_range_vf is None else self.clip_range_vf(self._current_progress_remaining)
        buf = self.rollout_buffer
        successor = next_step_index(buf.episode_starts)  # get() never flattens episode_starts: (n_steps, n_envs)
        logs = {k: [] for k in ("entropy", "pg", "value", "clip", "temporal", "spatial", "magnitude")}
        continue_training = True
        for epoch in range(self.n_epochs):
            approx_kl_divs = []
            for idx, data in _minibatches_with_indices(buf, self.batch_size):
                if self.smooth_samples is None:
                    values, log_prob, entropy = self.policy.evaluate_actions(data.observations, data.actions)
                else:
                    values, log_prob, entropy, mu = evaluate_with_mean(self.policy, data.observations, data.actions)
                values = values.flatten()
                advantages = data.advantages
                if self.normalize_advantage and len(advantages) > 1:
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
                ratio = th.exp(log_prob - data.old_log_prob)
                policy_loss = -th.min(advantages * ratio,
                                      advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)).mean()
                values_pred = values if clip_range_vf is None else data.old_values + th.clamp(
                    values - data.old_values, -clip_range_vf, clip_range_vf)
                value_loss = F.mse_loss(data.returns, values_pred)
                entropy_loss = -th.mean(-log_prob) if entropy is None else -th.mean(entropy)
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
                if self.smooth_samples is None:
                    loss = loss + self._smoothness(data.observations, idx, successor, logs)
                else:
                    loss = loss + self._smoothness_sampled(data.observations, mu, idx, successor, logs)

                logs["pg"].append(policy_loss.item())
                logs["clip"].append(th.mean((th.abs(ratio - 1) > clip_range).float()).item())
                logs["value"].append(value_loss.item())
                logs["entropy"].append(entropy_loss.item())
                with th.no_grad():
                    log_ratio = log_prob - data.old_log_prob
                    approx_kl_div = th.mean((th.exp(log_ratio) - 1) - log_ratio).cpu().numpy()
                    approx_kl_divs.append(approx_kl_div)
                if self.target_kl is not None and approx_kl_div > 1.5 * self.target_kl:
                    continue_training = False
                    if self.verbose >= 1:
                        print(f"Early stopping at step {epoch} due to reaching max kl: {approx_kl_div:.2f}")
                    break
                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
            self._n_updates += 1
            if not continue_training:
                break

        rec = self.logger.record
        rec("train/entropy_loss", np.mean(logs["entropy"]))
        rec("train/policy_gradient_loss", np.mean(logs["pg"]))
        rec("train/value_loss", np.mean(logs["value"]))
        rec("train/approx_kl", np.mean(approx_kl_divs))
        rec("train/clip_fraction", np.mean(logs["clip"]))
        rec("train/loss", loss.item())
        rec("train/explained_variance", explained_variance(buf.values.flatten(), buf.returns.flatten()))
        if hasattr(self.policy, "log_std"):
            rec("train/std", th.exp(self.policy.log_std).mean().item())
        for k in ("temporal", "spatial", "magnitude"):
            if logs[k]:
                rec(f"train/smooth_{k}", np.mean(logs[k]))  # action units: mean action distance, or its norm
        rec("train/n_updates", self._n_updates, exclude="tensorboard")
        rec("train/clip_range", clip_range)
        if clip_range_vf is not None:
            rec("train/clip_range_vf", clip_range_vf)

    def _smoothness(self, obs: th.Tensor, idx: np.ndarray, successor: np.ndarray, logs: dict):
        """lambda_T * temporal + lambda_S * spatial distance of the mean action + lambda_M * its norm
        (0 when every weight is off)."""
        total = 0.0
        if self.smooth_temporal == 0 and self.smooth_spatial == 0 and self.mean_action_penalty == 0:
            return total
        mu = mean_actions(self.policy, obs)
        if self.smooth_temporal > 0:
            nxt = successor[idx]
            keep = nxt >= 0
            if keep.any():
                obs_next = self.rollout_buffer.to_torch(self.rollout_buffer.observations[nxt[keep]])
                total = _add_term(total, self.smooth_temporal, mu[th.as_tensor(keep)] - mean_actions(self.policy, obs_next),
                                  "temporal", logs)
        if self.smooth_spatial > 0:
            near = obs + self.smooth_sigma * th.randn_like(obs)
            total = _add_term(total, self.smooth_spatial, mu - mean_actions(self.policy, near), "spatial", logs)
        if self.mean_action_penalty > 0:
            total = _add_term(total, self.mean_action_penalty, mu, "magnitude", logs)
        return total

    def _smoothness_sampled(self, obs: th.Tensor, mu: th.Tensor, idx: np.ndarray, successor: np.ndarray,
                            logs: dict):
        """The terms of :meth:`_smoothness` on the minibatch's first ``smooth_samples`` samples, ``mu``
        the loss's own mean action, the successors' and the perturbed means from one forward pass."""
        k = min(self.smooth_samples, len(idx))
        obs, mu, idx = obs[:k], mu[:k], idx[:k]
        total, parts = 0.0, []
        if self.smooth_temporal > 0:
            nxt = successor[idx]
            keep = nxt >= 0
            if keep.any():
                parts.append(self.rollout_buffer.to_torch(self.rollout_buffer.observations[nxt[keep]]))
        if self.smooth_spatial > 0:
            parts.append(obs + self.smooth_sigma * th.randn_like(obs))
        other = mean_actions(self.policy, th.cat(parts)) if parts else None
        if self.smooth_temporal > 0 and keep.any():
            total = _add_term(total, self.smooth_temporal, mu[th.as_tensor(keep)] - other[:int(keep.sum())],
                              "temporal", logs)
        if self.smooth_spatial > 0:
            total = _add_term(total, self.smooth_spatial, mu - other[-k:], "spatial", logs)
        if self.mean_action_penalty > 0:
            total = _add_term(total, self.mean_action_penalty, mu, "magnitude", logs)
        return total


def _add_term(total, weight: float, diff: th.Tensor, key: str, logs: dict):
    """``total + weight * E||diff||`` (the norm per sample, over the action), the mean logged under ``key``."""
    d = th.linalg.vector_norm(diff, dim=-1).mean()
    logs[key].append(d.item())
    return total + weight * d


def evaluate_with_mean(policy, obs: th.Tensor, actions: th.Tensor):
    """``policy.evaluate_actions(obs, actions)`` (stable-baselines3's ``ActorCriticPolicy``: values,
    log-probabilities, entropy) plus the Gaussian's mean, from the same forward pass."""
    features = policy.extract_features(obs)
    if policy.share_features_extractor:
        latent_pi, latent_vf = policy.mlp_extractor(features)
    else:
        latent_pi = policy.mlp_extractor.forward_actor(features[0])
        latent_vf = policy.mlp_extractor.forward_critic(features[1])
    distribution = policy._get_action_dist_from_latent(latent_pi)
    return (policy.value_net(latent_vf), distribution.log_prob(actions), distribution.entropy(),
            distribution.distribution.mean)


def _minibatches_with_indices(buf, batch_size: int):
    """What ``RolloutBuffer.get(batch_size)`` yields (the same ``np.random.permutation`` draw,
    the same flattening, the same samples), each minibatch with its flat indices."""
    total = buf.buffer_size * buf.n_envs
    indices = np.random.permutation(total)
    if not buf.generator_ready:
        for name in ("observations", "actions", "values", "log_probs", "advantages", "returns"):
            buf.__dict__[name] = buf.swap_and_flatten(buf.__dict__[name])
        buf.generator_ready = True
    size = total if batch_size is None else batch_size
    for start in range(0, total, size):
        idx = indices[start:start + size]
        yield idx, buf._get_samples(idx)
