#!/usr/bin/env python3
"""A PyTorch recurrent token-state model whose state update is gated by afg.

The model keeps N state tokens S [N x d]. Per frame it embeds the frame's patches into tokens x [P x d], lets the
state cross-attend to [pose token; x] and forms the candidate state Ŝ = S + Attn(S, x) + MLP(...). A plain recurrent
model then overwrites S ← Ŝ. Gated by afg, the update becomes

    S ← S + α·β ⊙ (Ŝ − S)       (α from the frame's novelty, β from the cross-attention, docs/gate-rules.md)

and only the lines marked `# afg` differ from the ungated model. Run: python3 torch_recurrent.py [--rule afg-img]
"""
import argparse

import torch

import afg


class TokenStateModel(torch.nn.Module):
    def __init__(self, tokens=16, dim=32, heads=2, patch=48):
        super().__init__()
        self.heads, self.head_dim = heads, dim // heads
        self.state0 = torch.nn.Parameter(torch.randn(tokens, dim) * 0.1)
        self.embed = torch.nn.Linear(patch, dim)
        self.pose_token = torch.nn.Parameter(torch.randn(1, dim) * 0.1)
        self.q, self.k, self.v = (torch.nn.Linear(dim, dim) for _ in range(3))
        self.mlp = torch.nn.Sequential(torch.nn.Linear(dim, 2 * dim), torch.nn.GELU(), torch.nn.Linear(2 * dim, dim))

    def forward(self, S, patches):
        x = self.embed(patches)                      # [P, d] image tokens
        keys = torch.cat([self.pose_token, x])       # [1 + P, d], pose key first
        q, k, v = self.q(S), self.k(keys), self.v(keys)
        split = lambda t: t.reshape(t.shape[0], self.heads, self.head_dim).transpose(0, 1)
        att = torch.softmax(split(q) @ split(k).transpose(1, 2) / self.head_dim ** 0.5, dim=-1)
        S_hat = S + (att @ split(v)).transpose(0, 1).reshape_as(S)
        S_hat = S_hat + self.mlp(S_hat)
        return S_hat, q, k, x.mean(0)                # Ŝ, the attention's q and k, and g = mean image token


def frames(count, patches=20, patch=48, seed=0):
    """A synthetic stream: a slowly drifting scene with a cut half-way (a novel frame)."""
    gen = torch.Generator().manual_seed(seed)
    scene = torch.randn(patches, patch, generator=gen)
    for t in range(count):
        if t == count // 2:
            scene = torch.randn(patches, patch, generator=gen)
        scene = scene + 0.05 * torch.randn(patches, patch, generator=gen)
        yield scene


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rule", default="afg-img", help="gate spec (docs/gate-rules.md)")
    ap.add_argument("--frames", type=int, default=12)
    args = ap.parse_args()
    torch.manual_seed(0)
    model = TokenStateModel().eval()
    N, d = model.state0.shape
    rule = afg.Rule(args.rule)                                                       # afg
    gate = rule.make_state(afg.GateShape(tokens=N, channels=d, image_feature_dim=d,  # afg
                                         patches=20, layers=1, heads=model.heads, head_dim=model.head_dim))
    with torch.no_grad():
        S = model.state0.detach().clone()
        for t, patches in enumerate(frames(args.frames)):
            S_hat, q, k, g = model(S, patches)
            rule.begin_frame(gate)                                                   # afg
            rule.observe_attention_layer(gate, 0, q.contiguous(), k.contiguous())   # afg
            report = rule.update(gate, S, S_hat.contiguous(), image_feature=g)      # afg: S in place (was S = S_hat)
            print(f"frame {t:2d}  alpha {report.alpha:.3f}  beta mean {report.beta_mean:.3f}  "
                  f"update norm {report.update_norm:.3f}{'  (bypass)' if report.bypass else ''}")


if __name__ == "__main__":
    main()
