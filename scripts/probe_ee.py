"""Linear probe: how well does a trained agent's representation locate the end effector?

Filters recorded episodes through the checkpoint's encoder and RSSM (eq. (1), posterior, the actions that were
actually taken), fits ridge regression from (a) the encoder embedding and (b) the model state (h_t, z_t) to the
true EE position on the even-numbered episodes, and prints the held-out RMS error per axis (odd episodes) next to
predicting the training mean. The agent sees only the image, so this is what it can know of where its hand is.

``--dynamics-steps K`` (default 5) also probes what the *model* believes an action does: from every frame's
posterior state it rolls the prior (eqs. (1a), (1b), the most likely z~ at each step, no sampling) K steps with a
constant action of +1 and of -1 along each axis, and reads the EE position of the two end states with the state
probe. Half their difference is the imagined displacement per K steps (the env moves the EE 5 mm per unit action
per step, so the truth is 5 K mm along that axis and 0 across). It prints the same for the reward head next to
eq. (11) at the true EE moved by the true displacement: does imagination see the reward rise toward the goal?
Reading imagined states with a probe fitted on posterior states is checked first: the recorded actions are
imagined K = 1 and 5 steps ahead from each frame, and the probe's error on those imagined states is printed next
to its error on the posterior states of the same frames.

Caveat: this push table is not a reliable reading of the dynamics. It gives a wrong-signed displacement on every
axis for models whose prior demonstrably uses the action with the right sign: negating the recorded actions raises
their KL(q || p), see ``scripts/diagnose_stall.py`` section 3. Sampling z~ instead of taking its mode gives the
same wrong signs, so the cause is not the mode. Constant +-1 actions held for K steps do not occur in the random
prefill data. Prefer the KL check for "does the model use action axis k?".

    simreal collect --env simreal/Reach-sim-v0 --policy expert --episodes 20 --out runs/probe_expert
    python3 scripts/probe_ee.py runs/learn_cpu_reach6 runs/probe_expert [more datasets ...]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from simreal import constants as C
from simreal.data import EpisodeDataset
from simreal.models.evaluate import load_agent
from simreal.tasks import ACTION_SCALE_M_S, CTRL_DT_S, REACH, REWARD_THRESHOLD_M, eq11_reward

STEP_M_PER_UNIT_ACTION = ACTION_SCALE_M_S * CTRL_DT_S  # EE displacement per unit action per control step (5 mm)


def ridge_fit(x: np.ndarray, y: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    mu, sd = x.mean(0), x.std(0) + 1e-6
    xs = (x - mu) / sd
    w = np.linalg.solve(xs.T @ xs + alpha * np.eye(xs.shape[1]), xs.T @ (y - y.mean(0)))
    return mu, sd, w, y.mean(0)


def ridge_predict(model, x: np.ndarray) -> np.ndarray:
    mu, sd, w, y0 = model
    return (x - mu) / sd @ w + y0


@torch.no_grad()
def episode_features(agent, ep: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Embedding (T, E), model state (T, F), predicted reward (T,) and the actor's mean action (T, A)."""
    wm = agent.world_model
    # torch.tensor copies: the reader's arrays are read-only, and torch.as_tensor would share them (with a warning).
    images = torch.tensor(ep[C.KEY_IMAGE])
    embed = wm.embed(images)  # (T, E)
    action = torch.tensor(ep[C.KEY_ACTION], dtype=torch.float32)[None]  # frame t holds a_{t-1}
    is_first = torch.tensor(ep[C.KEY_IS_FIRST], dtype=torch.bool)[None]
    post, _, _ = wm.rssm.observe(embed[None], action, is_first)
    feats = post.features()[0]
    reward, _ = wm.heads(feats)
    mean_action = agent.actor(feats).mean.clamp(-1.0, 1.0)
    return embed.numpy(), feats.numpy(), reward.numpy(), mean_action.numpy()


@torch.no_grad()
def imagine_mode(agent, feats: np.ndarray, actions: list[torch.Tensor]) -> torch.Tensor:
    """Roll the prior (eqs. (1a), (1b)) from states ``feats`` (N, F), one step per (N, A) action, taking the most
    likely z~ at each step (no sampling); returns the end features (N, F)."""
    rssm = agent.world_model.rssm
    f = torch.as_tensor(feats)
    deter, stoch = f[:, :rssm.deter_dim], f[:, rssm.deter_dim:]
    for action in actions:
        deter = rssm.deterministic_step(deter, stoch, action)
        stoch = torch.nn.functional.one_hot(rssm.prior_logits(deter).argmax(-1), rssm.classes).flatten(-2)
        stoch = stoch.to(deter.dtype)
    return torch.cat([deter, stoch], -1)


@torch.no_grad()
def imagined_push(agent, feats: np.ndarray, axis: int, sign: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Roll the prior ``steps`` steps from states ``feats`` (N, F) with action sign * e_axis (:func:`imagine_mode`).

    Returns the end features (N, F) and the imagined reward at the end (N,).
    """
    action = torch.zeros(len(feats), agent.action_dim)
    action[:, axis] = sign
    end = imagine_mode(agent, feats, [action] * steps)
    return end.numpy(), agent.world_model.heads(end)[0].numpy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("datasets", nargs="+")
    ap.add_argument("--alpha", type=float, default=10.0, help="ridge penalty on standardised features")
    ap.add_argument("--dynamics-steps", type=int, default=5, help="steps of the imagined-response probe (0: skip)")
    args = ap.parse_args()
    torch.manual_seed(0)
    agent, ckpt = load_agent(args.checkpoint)
    agent.eval()
    split: dict[str, dict[str, list[np.ndarray]]] = {
        s: {"embed": [], "state": [], "ee": [], "reward": [], "reward_pred": [], "actor": [], "goal": []}
        for s in ("train", "test")}
    keys = [C.KEY_IMAGE, C.KEY_ACTION, C.KEY_IS_FIRST, C.KEY_EE_POS_TRUE, C.KEY_REWARD, C.KEY_GOAL_POS]
    held_out: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for path in args.datasets:
        ds = EpisodeDataset.open(path)
        for i, ep in enumerate(ds.iter_episodes(keys=keys)):
            embed, state, reward_pred, actor = episode_features(agent, ep)
            part = split["train" if i % 2 == 0 else "test"]
            if i % 2 == 1:
                held_out.append((state, np.asarray(ep[C.KEY_EE_POS_TRUE]), np.asarray(ep[C.KEY_ACTION], np.float32)))
            for k, v in (("embed", embed), ("state", state), ("reward_pred", reward_pred), ("actor", actor),
                         ("ee", ep[C.KEY_EE_POS_TRUE]), ("reward", ep[C.KEY_REWARD]), ("goal", ep[C.KEY_GOAL_POS])):
                part[k].append(np.asarray(v)[1:])  # frame 0 has no reward
    data = {s: {k: np.concatenate(v) for k, v in d.items()} for s, d in split.items()}
    y_tr, y_te = data["train"]["ee"], data["test"]["ee"]
    print(f"checkpoint {ckpt['_file']}; {len(y_tr)} train / {len(y_te)} held-out frames")
    print(f"EE spread (std) in the held-out frames, mm: {np.round(1e3 * y_te.std(0), 1).tolist()}")
    print("| features | RMS error x mm | y mm | z mm | distance mm |")
    print("|---|---:|---:|---:|---:|")
    rows = {"training mean": np.broadcast_to(y_tr.mean(0), y_te.shape)}
    probes = {}
    for name in ("embed", "state"):
        probes[name] = model = ridge_fit(data["train"][name], y_tr, args.alpha)
        rows[f"{name} ({data['train'][name].shape[1]})"] = ridge_predict(model, data["test"][name])
    for name, pred in rows.items():
        err = pred - y_te
        rms = 1e3 * np.sqrt((err**2).mean(0))
        dist = 1e3 * np.sqrt((err**2).sum(1).mean())
        print(f"| {name} | {rms[0]:.1f} | {rms[1]:.1f} | {rms[2]:.1f} | {dist:.1f} |")
    every = {k: np.concatenate([data["train"][k], data["test"][k]]) for k in data["train"]}
    r, r_hat = every["reward"], every["reward_pred"]
    print(f"reward head on all frames: RMS error {np.sqrt(((r_hat - r) ** 2).mean()):.4f}, corr {np.corrcoef(r, r_hat)[0, 1]:.3f}")
    to_goal = every["goal"] - every["ee"]
    print("actor's mean action vs the direction to the goal, per axis (frames more than 1 cm off on that axis):")
    for k, axis in enumerate("xyz"):
        far = np.abs(to_goal[:, k]) > 0.01
        if far.any():
            agree = np.mean(np.sign(every["actor"][far, k]) == np.sign(to_goal[far, k]))
            side_means = []
            for side in (to_goal[:, k] > 0, to_goal[:, k] < 0):
                chosen = every["actor"][far & side, k]
                side_means.append(f"{chosen.mean():+.2f}" if chosen.size else "n/a (no frame)")
            print(f"  {axis}: sign agrees on {agree:.1%} of {int(far.sum())} frames; "
                  f"mean action where goal is +{axis}: {side_means[0]}, where -{axis}: {side_means[1]}")
    if args.dynamics_steps > 0:
        test = data["test"]
        print_rollout_check(agent, probes["state"], held_out)
        print_dynamics_probe(agent, probes["state"], test["state"], test["ee"], test["goal"], args.dynamics_steps)


@torch.no_grad()
def print_rollout_check(agent, state_probe, episodes: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                        steps: tuple[int, ...] = (1, 5)) -> None:
    """Probe error on states imagined with the recorded actions vs on posterior states, K steps ahead.

    episodes: (features (T, F), true EE (T, 3), actions (T, A)) of held-out episodes; frame t holds a_{t-1}.
    """
    for K in steps:
        err_imagined, err_posterior = [], []
        for feats, ee, actions in episodes:
            T = len(feats)
            if T <= K:
                continue
            end = imagine_mode(agent, feats[:T - K], [torch.as_tensor(actions[k:T - K + k]) for k in range(1, K + 1)])
            err_imagined.append(ridge_predict(state_probe, end.numpy()) - ee[K:])
            err_posterior.append(ridge_predict(state_probe, feats[K:]) - ee[K:])
        rms_im = 1e3 * np.sqrt((np.concatenate(err_imagined) ** 2).mean(0))
        rms_post = 1e3 * np.sqrt((np.concatenate(err_posterior) ** 2).mean(0))
        print(f"state probe on states imagined {K} step(s) ahead with the recorded actions: RMS x/y/z mm "
              f"{rms_im.round(1).tolist()} (on the posterior states of the same frames: {rms_post.round(1).tolist()})")


def print_dynamics_probe(agent, state_probe, feats: np.ndarray, ee: np.ndarray, goal: np.ndarray, steps: int) -> None:
    """The imagined response to constant actions along each axis (see the module docstring), on held-out frames."""
    true_mm = 1e3 * STEP_M_PER_UNIT_ACTION * steps
    print(f"imagined response to {steps} steps of a = +-1 along one axis (truth: {true_mm:.0f} mm along it, 0 across), "
          "EE read by the state probe, mean over frames:")
    print("| action axis | imagined dx mm | dy mm | dz mm | imagined reward change | eq. (11) change | sign agrees |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    diag = REACH.area_diagonal_m
    for k, axis in enumerate("xyz"):
        ends = {sgn: imagined_push(agent, feats, k, sgn, steps) for sgn in (1.0, -1.0)}
        disp = 1e3 * (ridge_predict(state_probe, ends[1.0][0]) - ridge_predict(state_probe, ends[-1.0][0])) / 2
        d_reward = (ends[1.0][1] - ends[-1.0][1]) / 2
        shift = np.zeros(3)
        shift[k] = STEP_M_PER_UNIT_ACTION * steps
        true_reward = {sgn: eq11_reward(np.linalg.norm(ee + sgn * shift - goal, axis=1), diag, REWARD_THRESHOLD_M)
                       for sgn in (1.0, -1.0)}
        d_true = (true_reward[1.0] - true_reward[-1.0]) / 2
        moving = np.abs(d_true) > 1e-6
        agree = np.mean(np.sign(d_reward[moving]) == np.sign(d_true[moving]))
        print(f"| {axis} | {disp[:, 0].mean():+.1f} | {disp[:, 1].mean():+.1f} | {disp[:, 2].mean():+.1f} | "
              f"{d_reward.mean():+.4f} (|.| {np.abs(d_reward).mean():.4f}) | {d_true.mean():+.4f} "
              f"(|.| {np.abs(d_true).mean():.4f}) | {agree:.1%} |")


if __name__ == "__main__":
    main()
