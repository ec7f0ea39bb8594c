"""Shared pieces of the Florence-2 reference tools: configurations that mirror the Rust presets
(model/src/florence2/config.rs) and the mapping from transformers' native Florence-2 parameter
names to the names in the original `microsoft/Florence-2-*` checkpoints."""

import re

from transformers import Florence2Config


def vision(dims, heads, projection_dim, depths=(1, 1, 9, 1), window=12, max_pos=50, max_t=100):
    return dict(
        in_channels=3,
        depths=list(depths),
        patch_size=[7, 3, 3, 3],
        patch_stride=[4, 2, 2, 2],
        patch_padding=[3, 1, 1, 1],
        patch_prenorm=[False, True, True, True],
        embed_dim=list(dims),
        num_heads=list(heads),
        num_groups=list(heads),
        window_size=window,
        drop_path_rate=0.0,
        mlp_ratio=4.0,
        qkv_bias=True,
        activation_function="gelu",
        projection_dim=projection_dim,
        max_temporal_embeddings=max_t,
        max_position_embeddings=max_pos,
    )


def text(vocab, d, layers, heads, ffn, max_pos=1024):
    return dict(
        model_type="bart",
        vocab_size=vocab,
        d_model=d,
        encoder_layers=layers,
        decoder_layers=layers,
        encoder_attention_heads=heads,
        decoder_attention_heads=heads,
        encoder_ffn_dim=ffn,
        decoder_ffn_dim=ffn,
        max_position_embeddings=max_pos,
        scale_embedding=False,
        activation_function="gelu",
        dropout=0.0,
        attention_dropout=0.0,
        activation_dropout=0.0,
    )


def config(name):
    """The `base` / `large` values of the released checkpoints' config.json, and `tiny`."""
    if name == "base":
        v = vision([128, 256, 512, 1024], [4, 8, 16, 32], 768)
        t = text(51289, 768, 6, 12, 3072)
    elif name == "large":
        v = vision([256, 512, 1024, 2048], [8, 16, 32, 64], 1024)
        t = text(51289, 1024, 12, 16, 4096)
    elif name == "tiny":
        v = vision([8, 16, 24, 32], [1, 2, 3, 4], 32, depths=(1, 1, 2, 1), window=4, max_pos=8, max_t=4)
        t = text(320, 32, 2, 4, 64, max_pos=64)
        t["decoder_layers"] = 1
    else:
        raise ValueError(name)
    cfg = Florence2Config(text_config=t, vision_config=v)
    cfg._attn_implementation = "eager"
    cfg.text_config._attn_implementation = "eager"
    cfg.vision_config._attn_implementation = "eager"
    return cfg


IMAGE_SIZE = {"base": 768, "large": 768, "tiny": 192}


def to_microsoft(name):
    """Native `Florence2Model` parameter name → original checkpoint name (None: not stored
    there, e.g. the tied encoder/decoder token tables)."""
    if re.match(r"^language_model\.(encoder|decoder)\.embed_tokens\.weight$", name):
        return None
    n = re.sub(r"^vision_tower\.convs\.(\d+)\.conv\.", r"vision_tower.convs.\1.proj.", name)
    m = re.match(r"^(vision_tower\.blocks\.\d+\.\d+\.(spatial|channel)_block)\.(.*)$", n)
    if m:
        prefix, kind, rest = m.groups()
        attn = "window_attn" if kind == "spatial" else "channel_attn"
        rest = re.sub(r"^conv([12])\.", r"conv\1.fn.dw.", rest)
        rest = re.sub(r"^norm1\.", f"{attn}.norm.", rest)
        rest = re.sub(rf"^{attn}\.(qkv|proj)\.", rf"{attn}.fn.\1.", rest)
        rest = re.sub(r"^norm2\.", "ffn.norm.", rest)
        rest = re.sub(r"^ffn\.(fc[12])\.", r"ffn.fn.net.\1.", rest)
        n = f"{prefix}.{rest}"
    n = n.replace("multi_modal_projector.image_projection.weight", "image_projection")
    n = n.replace("multi_modal_projector.image_position_embed.", "image_pos_embed.")
    n = n.replace("multi_modal_projector.", "")
    n = re.sub(r"^language_model\.", "language_model.model.", n)
    return n


def microsoft_state(state):
    """Renames a native state dict to the original names (transposing `image_projection`,
    which the original stores input-major)."""
    out = {}
    for k, v in state.items():
        n = to_microsoft(k)
        if n is None:
            continue
        out[n] = v.t() if n == "image_projection" else v
    return out
