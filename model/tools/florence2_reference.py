"""Writes the Florence-2 parity fixtures for model/tests/florence2_*.rs from the reference
implementation in `transformers` (native `Florence2Model`) and its image processor (Pillow), at
the versions pinned in requirements.txt.

  /var/tmp/geomvla-venv/bin/python model/tools/florence2_reference.py model/tests/fixtures

The reference model runs in float64 (on the f16-exact weights and the processor's f32 pixels), so
the stored f32 outputs carry only their final rounding and the Rust f32 tests measure their own
error alone.

Outputs (all seeded, no download):
  florence2_tiny.safetensors     random tiny Florence-2 (f16-exact values stored as f16) under the
                                 original microsoft checkpoint names, decoder included
  florence2_tiny_io.safetensors  per image case `{case}.`: the input image (u8, H×W×3), the
                                 processor's resized image (u8, S×S×3), vision features (B,H,W,C),
                                 image tokens and encoder output for the instruction;
                                 `normalize_table` (3, 256): the processor's pixel value of each
                                 channel and u8 level, so `pixel_values = table[c][resized]`;
                                 `input_ids` and `text_embeds` of the instruction;
                                 `batch.`: two different images with a long and a short (padded,
                                 masked) instruction, ids, mask and the three stage outputs;
                                 `mutant.{ln_eps,nudge}.{stage}`: the landscape case's stage
                                 outputs of two slightly wrong models (the tests must reject them);
                                 `resize.{i}.{input,output}`: Pillow bicubic resizes of small noise
                                 images around the pass-order rule;
                                 `grad.{name}`: gradients of a fixed read-out of the encoder output
  florence2_tokenizer.json       a small byte-level BPE tokenizer in BART's tokenizer.json layout
  florence2_tiny_io.json         instruction texts and ids, the cases, the mutations, the resize
                                 cases and the Pillow / transformers / torch versions
  florence2_names.json           name → shape of every encoder-side tensor of the base and large
                                 checkpoints (meta-device models with the released configs)
"""

import copy
import json
import os
import sys

import numpy as np
import PIL
import safetensors
import tokenizers
import torch
import transformers
from PIL import Image
from safetensors.torch import save_file
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, processors, trainers
from transformers import CLIPImageProcessor, Florence2Model

from florence2_common import IMAGE_SIZE, config, microsoft_state, to_microsoft

SEED = 20261213
INSTRUCTION = "pick up the red cube and place it in the blue bowl"
SHORT_INSTRUCTION = "open the drawer"
PAD_ID = 1
CORPUS = [
    INSTRUCTION,
    "open the drawer and put the cup inside",
    "stack the green block on the red block",
    "fold the towel then push it to the left",
    "pour the water from the bottle into the glass",
]
# name → (height, width) of the input image, resized to S×S (S = 192 for the tiny model).
CASES = {
    "landscape": (170, 250),  # grows vertically: horizontal pass first
    "portrait": (250, 170),  # shrinks vertically, widens: vertical pass first (Pillow ≥ 13)
    "square": (208, 208),  # shrinks equally both ways: horizontal pass first
}
# Two different images, with the long and the (padded) short instruction respectively.
BATCH = ["landscape", "portrait"]
MUTANT_CASE = "landscape"
LN_EPS = 1e-5
MUTANT_LN_EPS = 1e-6
# One value weight of a stage-2 window attention (row 50 of qkv is a `v` row), upstream of every
# compared stage.
NUDGED = ("vision_tower.blocks.2.0.spatial_block.window_attn.qkv.weight", (50, 7))
NUDGE_OF_RANGE = 1e-3
# (width, height, out_width, out_height) around Pillow's pass-order rule, see `vertical_first`.
RESIZE_CASES = [
    (13, 17, 10, 10),  # dh = 7 > 2·dw = 6: vertical first
    (13, 16, 10, 10),  # dh = 6 = 2·dw: horizontal first (the boundary)
    (9, 17, 10, 10),  # widens, shrinks vertically: vertical first
    (20, 14, 10, 10),  # dh = 4 < 2·dw = 20: horizontal first
    (8, 7, 10, 10),  # grows both ways: horizontal first
    (10, 17, 10, 10),  # vertical pass only
]
GRAD_NAMES = [
    "vision_tower.convs.0.proj.weight",
    "vision_tower.convs.2.norm.weight",
    "vision_tower.blocks.0.0.spatial_block.conv1.fn.dw.weight",
    "vision_tower.blocks.2.1.channel_block.channel_attn.fn.qkv.weight",
    "vision_tower.blocks.3.0.spatial_block.window_attn.fn.qkv.weight",
    "image_pos_embed.row_embeddings.weight",
    "image_projection",
    "language_model.model.shared.weight",
    "language_model.model.encoder.embed_positions.weight",
    "language_model.model.encoder.layers.1.fc1.weight",
]


def encoder_side(name):
    return not name.startswith("language_model.model.decoder.")


def names_fixture():
    out = {}
    for which in ["base", "large"]:
        cfg = config(which)
        with torch.device("meta"):
            model = Florence2Model(cfg)
        state = microsoft_state(model.state_dict())
        out[which] = {k: list(v.shape) for k, v in sorted(state.items()) if encoder_side(k)}
    return out


def tokenizer():
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    special = ["<s>", "<pad>", "</s>", "<unk>"]
    trainer = trainers.BpeTrainer(
        vocab_size=320, special_tokens=special, initial_alphabet=pre_tokenizers.ByteLevel.alphabet()
    )
    tok.train_from_iterator(CORPUS, trainer)
    tok.post_processor = processors.RobertaProcessing(sep=("</s>", 2), cls=("<s>", 0))
    return tok


def randomise(model, gen):
    """Weights of order one so every path matters, rounded to f16 so the f16 file is exact."""
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "norm" in name and name.endswith("weight"):
                v = 1.0 + 0.2 * (torch.rand(p.shape, generator=gen) - 0.5)
            elif name.endswith("bias"):
                v = 0.2 * (torch.rand(p.shape, generator=gen) - 0.5)
            elif "embed" in name or "shared" in name:
                v = 2.0 * torch.rand(p.shape, generator=gen) - 1.0
            else:
                fan_in = p[0].numel()
                v = (2.0 * torch.rand(p.shape, generator=gen) - 1.0) * (3.0 / fan_in) ** 0.5
            p.copy_(v.half().float())


def test_image(h, w, seed):
    """A smooth RGB8 pattern with noise (the landscape case is the earlier single fixture image)."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    noise = np.random.default_rng(seed).integers(0, 40, size=(h, w, 3))
    base = np.stack(
        [
            127 + 100 * np.sin(xx / 13.0 + yy / 29.0),
            127 + 100 * np.cos(xx / 7.0 - yy / 11.0),
            (xx + 2 * yy) % 256,
        ],
        axis=-1,
    )
    return np.clip(base + noise - 20, 0, 255).astype(np.uint8)


def image_processor(size):
    """The Florence-2 processor's image half (the released preprocessor_config.json)."""
    return CLIPImageProcessor(
        do_resize=True,
        size={"height": size, "width": size},
        resample=3,
        do_center_crop=False,
        do_rescale=True,
        rescale_factor=1 / 255,
        do_normalize=True,
        image_mean=[0.485, 0.456, 0.406],
        image_std=[0.229, 0.224, 0.225],
        do_convert_rgb=True,
    )


def vertical_first(w, h, out_w, out_h):
    """Pillow 13.0.0's pass order, src/libImaging/Resample.c `ImagingResampleInner`:
    `horizontal_first = !((imIn->ysize - ysize) > 0 && (imIn->ysize - ysize) > (imIn->xsize -
    xsize) * 2)` — the whole source image's height and width against the target's (a crop box is
    not involved). Pillow 12.0.0 always ran the horizontal pass first."""
    return (h - out_h) > 0 and (h - out_h) > 2 * (w - out_w)


def pillow_bicubic(image, out_w, out_h):
    return np.asarray(Image.fromarray(image).resize((out_w, out_h), Image.Resampling.BICUBIC))


def pillow_two_passes(image, out_w, out_h, vertical):
    """The same resize as two one-axis Pillow resizes in a chosen order (u8 in between)."""
    h, w = image.shape[:2]
    first = (w, out_h) if vertical else (out_w, h)
    return pillow_bicubic(pillow_bicubic(image, *first), out_w, out_h)


def check_pass_order(image, out_w, out_h):
    """Asserts that Pillow's one-call resize is the two-pass resize in the order `vertical_first`
    predicts; returns the fraction of u8 values the other order changes."""
    h, w = image.shape[:2]
    vertical = vertical_first(w, h, out_w, out_h)
    got = pillow_bicubic(image, out_w, out_h)
    assert np.array_equal(got, pillow_two_passes(image, out_w, out_h, vertical)), (w, h)
    if w == out_w or h == out_h:
        return 0.0
    return float(np.mean(got != pillow_two_passes(image, out_w, out_h, not vertical)))


def normalize_table(processor):
    """(3, 256): the processor's pixel value for each channel and u8 level."""
    ramp = np.repeat(np.arange(256, dtype=np.uint8).reshape(16, 16, 1), 3, axis=2)
    px = processor(images=ramp, do_resize=False, return_tensors="np")["pixel_values"][0]
    return px.reshape(3, 256)


def resized_levels(pixels, table):
    """The processor's resized u8 image (S×S×3) behind its pixel values, asserting that every
    pixel is exactly `table[c][level]`."""
    px = pixels[0].numpy()
    levels = np.stack([np.searchsorted(table[c], px[c]) for c in range(3)], axis=-1)
    assert levels.max() < 256
    for c in range(3):
        assert np.array_equal(table[c][levels[..., c]], px[c]), "pixels are not table[resized]"
    return levels.astype(np.uint8)


def stage_outputs(model, pixels, ids, text_mask=None):
    """The compared stages: DaViT features (B,H,W,C), image tokens, encoder output."""
    with torch.no_grad():
        features = model.vision_tower(pixels)  # (B, C, H, W)
        image_tokens = model.multi_modal_projector(features)
        joint = torch.cat([image_tokens, model.get_input_embeddings()(ids)], dim=1)
        mask = None
        if text_mask is not None:
            ones = torch.ones(ids.shape[0], image_tokens.shape[1], dtype=torch.long)
            mask = torch.cat([ones, text_mask], dim=1)
        encoded = model.language_model.encoder(inputs_embeds=joint, attention_mask=mask).last_hidden_state
    return {
        "vision_features": features.permute(0, 2, 3, 1),
        "image_tokens": image_tokens,
        "encoder_output": encoded,
    }


def with_ln_eps(model, eps):
    m = copy.deepcopy(model)
    norms = [mod for mod in m.modules() if isinstance(mod, torch.nn.LayerNorm)]
    assert norms and all(n.eps == LN_EPS for n in norms)
    for n in norms:
        n.eps = eps
    return m, len(norms)


def with_nudge(model, name, index, of_range):
    m = copy.deepcopy(model)
    with torch.no_grad():
        p = dict(m.named_parameters())[name]
        delta = of_range * (p.max() - p.min()).item()
        p[index] += delta
    return m, delta


def gradients(model, pixels, ids):
    """Gradients of a fixed linear read-out of the encoder output w.r.t. a spread of weights, for
    the Rust backward pass (conv, depthwise conv, both attentions, norms, tables)."""
    model.zero_grad()
    out = model.language_model.encoder(
        inputs_embeds=torch.cat(
            [model.multi_modal_projector(model.vision_tower(pixels)), model.get_input_embeddings()(ids)],
            dim=1,
        )
    ).last_hidden_state
    readout = torch.sin(torch.arange(out.numel(), dtype=out.dtype) * 0.1).reshape(out.shape)
    (out * readout).sum().backward()
    native = {k: p.grad for k, p in model.named_parameters() if p.grad is not None}
    grads = {k: v for k, v in microsoft_state(native).items() if k in GRAD_NAMES}
    assert sorted(grads) == sorted(GRAD_NAMES), sorted(set(GRAD_NAMES) - set(grads))
    model.zero_grad()
    return grads


def f32(t):
    return t.detach().float().contiguous()


def main(out_dir):
    os.makedirs(out_dir, exist_ok=True)
    gen = torch.Generator().manual_seed(SEED)
    torch.manual_seed(SEED)

    cfg = config("tiny")
    model = Florence2Model(cfg).eval()
    randomise(model, gen)
    state = {k: v.contiguous().half() for k, v in microsoft_state(model.state_dict()).items()}
    save_file(state, os.path.join(out_dir, "florence2_tiny.safetensors"))
    model = model.double()

    tok = tokenizer()
    tok.save(os.path.join(out_dir, "florence2_tokenizer.json"))
    ids = tok.encode(INSTRUCTION).ids
    short = tok.encode(SHORT_INSTRUCTION).ids
    assert len(short) < len(ids)
    input_ids = torch.tensor([ids])

    s = IMAGE_SIZE["tiny"]
    processor = image_processor(s)
    table = normalize_table(processor)
    io = {"normalize_table": torch.from_numpy(table.copy()), "input_ids": input_ids}
    with torch.no_grad():
        io["text_embeds"] = f32(model.get_input_embeddings()(input_ids))
    cases, pixels = [], {}
    for i, (name, (h, w)) in enumerate(CASES.items()):
        image = test_image(h, w, SEED + i)
        px = processor(images=image, return_tensors="pt")["pixel_values"]
        assert px.dtype == torch.float32 and px.shape == (1, 3, s, s)
        resized = resized_levels(px, table)
        assert np.array_equal(resized, pillow_bicubic(image, s, s))
        other = check_pass_order(image, s, s)
        pixels[name] = px.double()
        io[f"{name}.image_rgb8"] = torch.from_numpy(image.copy())
        io[f"{name}.resized_rgb8"] = torch.from_numpy(resized.copy())
        for stage, t in stage_outputs(model, pixels[name], input_ids).items():
            io[f"{name}.{stage}"] = f32(t)
        vertical = vertical_first(w, h, s, s)
        cases.append({"name": name, "height": h, "width": w, "vertical_first": vertical})
        print(f"{name} {w}×{h}: vertical first {vertical}, other order changes {100 * other:.1f} % of u8")

    # Two different images; the short instruction is right-padded with <pad> and masked out.
    batch_ids = torch.tensor([ids, short + [PAD_ID] * (len(ids) - len(short))])
    text_mask = torch.tensor([[1] * len(ids), [1] * len(short) + [0] * (len(ids) - len(short))])
    batch = stage_outputs(model, torch.cat([pixels[n] for n in BATCH]), batch_ids, text_mask)
    io["batch.input_ids"] = batch_ids
    io["batch.text_mask"] = text_mask
    io.update({f"batch.{stage}": f32(t) for stage, t in batch.items()})

    # Slightly wrong models: the parity comparison must tell their outputs from the true ones.
    eps_model, n_norms = with_ln_eps(model, MUTANT_LN_EPS)
    nudge_name, nudge_index = NUDGED
    nudge_model, delta = with_nudge(model, nudge_name, nudge_index, NUDGE_OF_RANGE)
    for tag, m in [("ln_eps", eps_model), ("nudge", nudge_model)]:
        for stage, t in stage_outputs(m, pixels[MUTANT_CASE], input_ids).items():
            io[f"mutant.{tag}.{stage}"] = f32(t)
            true = io[f"{MUTANT_CASE}.{stage}"].double()
            moved = (t - true).abs().max().item() / true.abs().max().item()
            print(f"mutant {tag:6} {stage:15} max|Δ|/max|ref| {moved:.2e}")

    rng = np.random.default_rng(SEED)
    resize_cases = []
    for i, (w, h, ow, oh) in enumerate(RESIZE_CASES):
        image = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
        other = check_pass_order(image, ow, oh)
        two_passes = w != ow and h != oh
        assert other > 0 or not two_passes, f"resize case {i} does not tell the pass orders apart"
        io[f"resize.{i}.input"] = torch.from_numpy(image)
        io[f"resize.{i}.output"] = torch.from_numpy(pillow_bicubic(image, ow, oh).copy())
        vertical = vertical_first(w, h, ow, oh)
        resize_cases.append({"width": w, "height": h, "out_width": ow, "out_height": oh, "vertical_first": vertical})

    grads = gradients(model, pixels[MUTANT_CASE], input_ids)
    io.update({f"grad.{k}": f32(v) for k, v in grads.items()})
    save_file(io, os.path.join(out_dir, "florence2_tiny_io.safetensors"))

    meta = {
        "instruction": INSTRUCTION,
        "short_instruction": SHORT_INSTRUCTION,
        "input_ids": ids,
        "short_input_ids": short,
        "pad_id": PAD_ID,
        "image_size": s,
        "cases": cases,
        "batch": BATCH,
        "mutants": {
            "case": MUTANT_CASE,
            "ln_eps": {"eps": MUTANT_LN_EPS, "instead_of": LN_EPS, "layer_norms": n_norms},
            "nudge": {"weight": to_microsoft(nudge_name), "index": list(nudge_index), "delta": delta, "of_range": NUDGE_OF_RANGE},
        },
        "resize_cases": resize_cases,
        "grad_case": MUTANT_CASE,
        "grad_names": GRAD_NAMES,
        "reference_dtype": "float64",
        "seed": SEED,
        "versions": {
            "pillow": PIL.__version__,
            "transformers": transformers.__version__,
            "torch": torch.__version__,
            "numpy": np.__version__,
            "tokenizers": tokenizers.__version__,
            "safetensors": safetensors.__version__,
        },
    }
    with open(os.path.join(out_dir, "florence2_tiny_io.json"), "w") as f:
        json.dump(meta, f, indent=1)
        f.write("\n")
    with open(os.path.join(out_dir, "florence2_names.json"), "w") as f:
        json.dump(names_fixture(), f, indent=0, sort_keys=True)
        f.write("\n")
    for k, v in io.items():
        print(f"{k:40} {tuple(v.shape)} {v.dtype}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "model/tests/fixtures")
