#!/usr/bin/python3
"""Independent PyTorch reference of matgat's MAT and MAT-GAT, and the golden-file writer.

Written from the architecture in shared/spec/mat-facts.md (MAT's ma_transformer.py, read, not
copied): post-LN encoder/decoder blocks, minGPT-style attention, MAT's reversed cross-attention
(query = encoder output, key = value = decoder stream, causally masked), shifted one-hot actions
with a start token, masked categorical (-1e10 logits) or Gaussian with std = 0.5 * sigmoid(theta).
MAT-GAT replaces the encoder's self-attention by a GAT layer (Velickovic et al. 2018) over the
agent graph, computed here densely from an adjacency mask (the C++ side runs the sparse kernel).

Everything runs in float64 on float32-representable parameters and inputs, so the file holds the
exact answers the float32 C++ model must reproduce within 1e-4. The rollout reference is MAT's
own autoregressive loop (the whole decoder re-run for each agent, no key/value cache), which is
independent of the C++ cached decoder.

Usage: /usr/bin/python3 scripts/torch_ref/mat_ref.py tests/testdata/model_golden_v1.bin
(needs python3-torch from Debian; CI never runs this, it only reads the committed file).

File format (little endian): b"MATGATGD", u32 version = 1, u32 record count, then per record:
u32 name length, name (utf-8), u32 dtype (0 f32, 1 i32, 2 u8), u32 ndim, u32 dims[ndim], data.
"""
import math
import struct
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F

torch.set_default_dtype(torch.float64)
VERSION = 1


class SelfAttention(nn.Module):
    def __init__(self, c, h, causal):
        super().__init__()
        self.q, self.k, self.v, self.proj = (nn.Linear(c, c) for _ in range(4))
        self.h, self.causal = h, causal

    def forward(self, key, value, query):
        B, L, C = query.shape
        D = C // self.h
        k = self.k(key).view(B, L, self.h, D).transpose(1, 2)
        q = self.q(query).view(B, L, self.h, D).transpose(1, 2)
        v = self.v(value).view(B, L, self.h, D).transpose(1, 2)
        att = q @ k.transpose(-2, -1) / math.sqrt(D)
        if self.causal:
            mask = torch.tril(torch.ones(L, L, dtype=torch.bool))
            att = att.masked_fill(~mask, float("-inf"))
        att = F.softmax(att, dim=-1)
        y = (att @ v).transpose(1, 2).contiguous().view(B, L, C)
        return self.proj(y)


class Gat(nn.Module):
    """e_ij = LeakyReLU(a_l.Wh_i + a_r.Wh_j, 0.2) over j in N(i); alpha = softmax_j; sum alpha Wh_j."""

    def __init__(self, c, h, mean_heads):
        super().__init__()
        self.f = c if mean_heads else c // h
        self.h, self.mean_heads = h, mean_heads
        self.W = nn.Parameter(torch.zeros(c, h * self.f))  # (in, out), as matgat stores it
        self.a_l = nn.Parameter(torch.zeros(h, self.f))
        self.a_r = nn.Parameter(torch.zeros(h, self.f))

    def forward(self, x, adj):  # x (B, A, C), adj (B, A, A) bool, adj[b, i, j]: i attends to j
        B, A, _ = x.shape
        wh = (x @ self.W).view(B, A, self.h, self.f)
        s_l = (wh * self.a_l).sum(-1)  # (B, A, H)
        s_r = (wh * self.a_r).sum(-1)
        e = F.leaky_relu(s_l[:, :, None, :] + s_r[:, None, :, :], 0.2)  # (B, i, j, H)
        e = e.masked_fill(~adj[..., None], float("-inf"))
        alpha = F.softmax(e, dim=2)
        out = torch.einsum("bijh,bjhf->bihf", alpha, wh)
        return out.mean(2) if self.mean_heads else out.reshape(B, A, self.h * self.f)


def mlp(c):
    return nn.Sequential(nn.Linear(c, c), nn.GELU(), nn.Linear(c, c))


class EncodeBlock(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        c = cfg["C"]
        self.ln1, self.ln2 = nn.LayerNorm(c), nn.LayerNorm(c)
        self.gat = cfg["kind"] == "mat-gat"
        if self.gat:
            self.mix = Gat(c, cfg["H"], cfg["heads"] == "mean")
        else:
            self.mix = SelfAttention(c, cfg["H"], causal=False)
        self.fc = mlp(c)

    def forward(self, x, adj):
        m = self.mix(x, adj) if self.gat else self.mix(x, x, x)
        x = self.ln1(x + m)
        return self.ln2(x + self.fc(x))


class DecodeBlock(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        c = cfg["C"]
        self.ln1, self.ln2, self.ln3 = nn.LayerNorm(c), nn.LayerNorm(c), nn.LayerNorm(c)
        self.self_attn = SelfAttention(c, cfg["H"], causal=True)
        self.cross_attn = SelfAttention(c, cfg["H"], causal=True)
        self.fc = mlp(c)

    def forward(self, x, rep):
        x = self.ln1(x + self.self_attn(x, x, x))
        x = self.ln2(rep + self.cross_attn(key=x, value=x, query=rep))
        return self.ln3(x + self.fc(x))


def head(c, out):
    return nn.Sequential(nn.Linear(c, c), nn.GELU(), nn.LayerNorm(c), nn.Linear(c, out))


class Model(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        c, o, k = cfg["C"], cfg["O"], cfg["K"]
        self.cfg = cfg
        self.obs_ln, self.obs_fc = nn.LayerNorm(o), nn.Linear(o, c)
        self.enc_ln = nn.LayerNorm(c)
        self.enc = nn.ModuleList(EncodeBlock(cfg) for _ in range(cfg["n_block"]))
        self.vhead = head(c, 1)
        if cfg["discrete"]:
            self.act_emb = nn.Linear(k + 1, c, bias=False)
        else:
            self.act_emb = nn.Linear(k, c)
            self.log_std = nn.Parameter(torch.ones(k))
        self.dec_ln = nn.LayerNorm(c)
        self.dec = nn.ModuleList(DecodeBlock(cfg) for _ in range(cfg["n_block"]))
        self.phead = head(c, k)

    def encode(self, obs, adj):
        x = self.enc_ln(F.gelu(self.obs_fc(self.obs_ln(obs))))
        for b in self.enc:
            x = b(x, adj)
        return self.vhead(x).squeeze(-1), x

    def decode(self, shifted, rep):
        x = self.dec_ln(F.gelu(self.act_emb(shifted)))
        for b in self.dec:
            x = b(x, rep)
        return self.phead(x)

    def shifted(self, actions):
        B, A = actions.shape[:2]
        k = self.cfg["K"]
        if self.cfg["discrete"]:
            s = torch.zeros(B, A, k + 1)
            s[:, 0, 0] = 1
            s[:, 1:, 1:] = F.one_hot(actions[:, :-1].long(), k).double()
        else:
            s = torch.zeros(B, A, k)
            s[:, 1:, :] = actions[:, :-1, :]
        return s

    def dist(self, out, avail):
        if self.cfg["discrete"]:
            logits = out.masked_fill(avail == 0, -1e10)
            return torch.distributions.Categorical(logits=logits)
        std = 0.5 * torch.sigmoid(self.log_std)
        return torch.distributions.Normal(out, std)

    def evaluate(self, obs, avail, adj, actions):
        value, rep = self.encode(obs, adj)
        d = self.dist(self.decode(self.shifted(actions), rep), avail)
        return d.log_prob(actions), d.entropy(), value

    def greedy_act(self, obs, avail, adj):
        """MAT's rollout loop: rerun the whole decoder for each agent, take position i."""
        value, rep = self.encode(obs, adj)
        B, A = obs.shape[:2]
        k = self.cfg["K"]
        if self.cfg["discrete"]:
            shifted = torch.zeros(B, A, k + 1)
            shifted[:, 0, 0] = 1
            acts = torch.zeros(B, A, dtype=torch.long)
            logp = torch.zeros(B, A)
        else:
            shifted = torch.zeros(B, A, k)
            acts = torch.zeros(B, A, k)
            logp = torch.zeros(B, A, k)
        for i in range(A):
            out = self.decode(shifted, rep)[:, i]
            d = self.dist(out, avail[:, i] if avail is not None else None)
            a = d.probs.argmax(-1) if self.cfg["discrete"] else out
            acts[:, i] = a
            logp[:, i] = d.log_prob(a)
            if i + 1 < A:
                if self.cfg["discrete"]:
                    shifted[:, i + 1, 1:] = F.one_hot(a, k).double()
                else:
                    shifted[:, i + 1, :] = a
        return acts, logp, value


def f32(t):
    """Round to float32-representable values (the C++ side's inputs), kept in float64."""
    return t.float().double()


def matgat_params(model):
    """(name, parameter, transposed) for every parameter, named as model/params.cpp names them;
    transposed = stored as the transpose of the torch tensor (nn.Linear weights)."""
    out = []
    cfg = model.cfg

    def lin(name, m):
        out.append((name + ".W", m.weight, True))
        if m.bias is not None:
            out.append((name + ".b", m.bias, False))

    def ln(name, m):
        out.append((name + ".g", m.weight, False))
        out.append((name + ".b", m.bias, False))

    def attn(name, a):
        for p in ("q", "k", "v", "proj"):
            lin(f"{name}.{p}", getattr(a, p))

    ln("encoder.obs_ln", model.obs_ln)
    lin("encoder.obs_fc", model.obs_fc)
    ln("encoder.ln", model.enc_ln)
    for l, b in enumerate(model.enc):
        p = f"encoder.block{l}"
        ln(p + ".ln1", b.ln1)
        ln(p + ".ln2", b.ln2)
        if b.gat:
            out += [(p + ".gat.W", b.mix.W, False), (p + ".gat.a_l", b.mix.a_l, False), (p + ".gat.a_r", b.mix.a_r, False)]
        else:
            attn(p + ".attn", b.mix)
        lin(p + ".fc1", b.fc[0])
        lin(p + ".fc2", b.fc[2])
    lin("encoder.vhead.fc1", model.vhead[0])
    ln("encoder.vhead.ln", model.vhead[2])
    lin("encoder.vhead.fc2", model.vhead[3])
    lin("decoder.act_emb", model.act_emb)
    ln("decoder.ln", model.dec_ln)
    for l, b in enumerate(model.dec):
        p = f"decoder.block{l}"
        ln(p + ".ln1", b.ln1)
        ln(p + ".ln2", b.ln2)
        ln(p + ".ln3", b.ln3)
        attn(p + ".self_attn", b.self_attn)
        attn(p + ".cross_attn", b.cross_attn)
        lin(p + ".fc1", b.fc[0])
        lin(p + ".fc2", b.fc[2])
    lin("decoder.phead.fc1", model.phead[0])
    ln("decoder.phead.ln", model.phead[2])
    lin("decoder.phead.fc2", model.phead[3])
    if not cfg["discrete"]:
        out.append(("decoder.log_std", model.log_std, False))
    return out


class Writer:
    def __init__(self):
        self.records = []

    def add(self, name, t, dtype):
        t = t.detach().contiguous()
        if dtype == 0:
            data = t.float().numpy().astype("<f4").tobytes()
        elif dtype == 1:
            data = t.int().numpy().astype("<i4").tobytes()
        else:
            data = t.to(torch.uint8).numpy().tobytes()
        dims = list(t.shape)
        head = struct.pack("<I", len(name)) + name.encode() + struct.pack("<II", dtype, len(dims))
        head += struct.pack(f"<{len(dims)}I", *dims)
        self.records.append(head + data)

    def write(self, path):
        with open(path, "wb") as f:
            f.write(b"MATGATGD" + struct.pack("<II", VERSION, len(self.records)))
            for r in self.records:
                f.write(r)


def run_case(w, tag, cfg, seed):
    g = torch.Generator().manual_seed(seed)
    model = Model(cfg)
    # random parameters of a scale that exercises every path (not MAT's init, whose 0.01 gains
    # would leave attention uniform); layernorm gains near 1
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("log_std") or (p.dim() == 1 and "ln" in name and name.endswith("weight")):
                p.copy_(f32(1.0 + 0.3 * (2 * torch.rand(p.shape, generator=g) - 1)))
            else:
                p.copy_(f32(0.5 * (2 * torch.rand(p.shape, generator=g) - 1)))
    B, A, O, K = cfg["B"], cfg["A"], cfg["O"], cfg["K"]
    obs = f32(4 * torch.rand(B, A, O, generator=g) - 2)
    adj = torch.rand(B, A, A, generator=g) < 0.5
    adj |= torch.eye(A, dtype=torch.bool)[None]
    if cfg["discrete"]:
        avail = (torch.rand(B, A, K, generator=g) < 0.6).to(torch.uint8)
        actions = torch.randint(0, K, (B, A), generator=g)
        avail.scatter_(2, actions[..., None], 1)
        avail[:, :, 0] = 1  # keep a stable greedy reference: plenty of available choices
        per = (B, A)
    else:
        avail = None
        actions = f32(2 * torch.rand(B, A, K, generator=g) - 1)
        per = (B, A, K)
    dlogp = f32(2 * torch.rand(per, generator=g) - 1)
    dent = f32(2 * torch.rand(per, generator=g) - 1)
    dval = f32(2 * torch.rand(B, A, generator=g) - 1)

    logp, ent, value = model.evaluate(obs, avail, adj, actions)
    loss = (dlogp * logp).sum() + (dent * ent).sum() + (dval * value).sum()
    model.zero_grad()
    loss.backward()
    with torch.no_grad():
        g_acts, g_logp, g_value = model.greedy_act(obs, avail, adj)

    # CSR of the adjacency over B*A global node ids, rows sorted
    row_ptr, col_idx = [0], []
    for b in range(B):
        for i in range(A):
            col_idx += [b * A + j for j in range(A) if adj[b, i, j]]
            row_ptr.append(len(col_idx))

    kind = {"mat": 0, "mat-gat": 1}[cfg["kind"]]
    conf = [kind, int(cfg["discrete"]), A, O, K, cfg["C"], cfg["H"], cfg["n_block"], B, int(cfg["heads"] == "mean")]
    w.add(f"{tag}/config", torch.tensor(conf), 1)
    for name, p, tr in matgat_params(model):
        w.add(f"{tag}/param/{name}", p.t() if tr else p, 0)
        w.add(f"{tag}/grad/{name}", p.grad.t() if tr else p.grad, 0)
    w.add(f"{tag}/obs", obs, 0)
    if avail is not None:
        w.add(f"{tag}/avail", avail, 2)
        w.add(f"{tag}/actions", actions, 1)
    else:
        w.add(f"{tag}/actions_cont", actions, 0)
    w.add(f"{tag}/row_ptr", torch.tensor(row_ptr), 1)
    w.add(f"{tag}/col_idx", torch.tensor(col_idx), 1)
    w.add(f"{tag}/dlogp", dlogp, 0)
    w.add(f"{tag}/dentropy", dent, 0)
    w.add(f"{tag}/dvalue", dval, 0)
    w.add(f"{tag}/out/logp", logp, 0)
    w.add(f"{tag}/out/entropy", ent, 0)
    w.add(f"{tag}/out/value", value, 0)
    w.add(f"{tag}/greedy/actions", g_acts, 1 if cfg["discrete"] else 0)
    w.add(f"{tag}/greedy/logp", g_logp, 0)
    w.add(f"{tag}/greedy/value", g_value, 0)


CASES = [
    ("mat_discrete", dict(kind="mat", discrete=True, A=4, O=7, K=5, C=16, H=2, n_block=1, B=3, heads="concat"), 1),
    ("matgat_discrete", dict(kind="mat-gat", discrete=True, A=4, O=7, K=5, C=16, H=2, n_block=1, B=3, heads="concat"), 2),
    ("mat_continuous", dict(kind="mat", discrete=False, A=3, O=6, K=2, C=8, H=1, n_block=2, B=3, heads="concat"), 3),
    ("matgat_continuous", dict(kind="mat-gat", discrete=False, A=3, O=6, K=2, C=8, H=2, n_block=2, B=3, heads="mean"), 4),
]


def main():
    path = sys.argv[1] if len(sys.argv) > 1 else "tests/testdata/model_golden_v1.bin"
    w = Writer()
    for tag, cfg, seed in CASES:
        run_case(w, tag, cfg, seed)
    w.write(path)
    print(f"wrote {path}: {len(w.records)} records, torch {torch.__version__}")


if __name__ == "__main__":
    main()
