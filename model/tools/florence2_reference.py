"""Writes the Florence-2 parity fixtures for model/tests/florence2_*.rs from the reference
implementation in `transformers` (native `Florence2Model`, versions in requirements.txt).

  /var/tmp/geomvla-venv/bin/python model/tools/florence2_reference.py model/tests/fixtures

Outputs (all seeded, no download):
  florence2_tiny.safetensors     random tiny Florence-2 (f16-exact values stored as f16) under the
                                 original microsoft checkpoint names, decoder included
  florence2_tiny_io.safetensors  input image (u8), processor pixels, token ids, vision features
                                 (B,H,W,C), image tokens, text embeddings, encoder output, and a
                                 padded two-instruction batch with its mask and encoder output
  florence2_tokenizer.json       a small byte-level BPE tokenizer in BART's tokenizer.json layout
  florence2_tiny_io.json         instruction text and the reference token ids
  florence2_names.json           name → shape of every encoder-side tensor of the base and large
                                 checkpoints (meta-device models with the released configs)
"""

import json
import os
import sys

import numpy as np
import torch
from safetensors.torch import save_file
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, processors, trainers
from transformers import CLIPImageProcessor, Florence2Model

from florence2_common import IMAGE_SIZE, config, microsoft_state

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


def main(out_dir):
    os.makedirs(out_dir, exist_ok=True)
    gen = torch.Generator().manual_seed(SEED)
    torch.manual_seed(SEED)

    cfg = config("tiny")
    model = Florence2Model(cfg).eval()
    randomise(model, gen)
    state = {k: v.contiguous().half() for k, v in microsoft_state(model.state_dict()).items()}
    save_file(state, os.path.join(out_dir, "florence2_tiny.safetensors"))

    tok = tokenizer()
    tok.save(os.path.join(out_dir, "florence2_tokenizer.json"))
    ids = tok.encode(INSTRUCTION).ids

    # A smooth, non-square RGB8 image: shrinks horizontally and grows vertically to 192×192.
    h, w = 170, 250
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    rng = np.random.default_rng(SEED)
    noise = rng.integers(0, 40, size=(h, w, 3))
    base = np.stack(
        [
            127 + 100 * np.sin(xx / 13.0 + yy / 29.0),
            127 + 100 * np.cos(xx / 7.0 - yy / 11.0),
            (xx + 2 * yy) % 256,
        ],
        axis=-1,
    )
    image = np.clip(base + noise - 20, 0, 255).astype(np.uint8)
    s = IMAGE_SIZE["tiny"]
    processor = CLIPImageProcessor(
        do_resize=True,
        size={"height": s, "width": s},
        resample=3,
        do_center_crop=False,
        do_rescale=True,
        rescale_factor=1 / 255,
        do_normalize=True,
        image_mean=[0.485, 0.456, 0.406],
        image_std=[0.229, 0.224, 0.225],
        do_convert_rgb=True,
    )
    pixels = processor(images=image, return_tensors="pt")["pixel_values"].float()

    with torch.no_grad():
        features = model.vision_tower(pixels)  # (B, C, H, W)
        image_tokens = model.multi_modal_projector(features)
        input_ids = torch.tensor([ids], dtype=torch.long)
        text_embeds = model.get_input_embeddings()(input_ids)
        joint = torch.cat([image_tokens, text_embeds], dim=1)
        encoded = model.language_model.encoder(inputs_embeds=joint).last_hidden_state

        # A padded batch: the short instruction is right-padded with <pad> and masked out.
        short = tok.encode(SHORT_INSTRUCTION).ids
        batch_ids = torch.tensor([ids, short + [PAD_ID] * (len(ids) - len(short))])
        text_mask = torch.tensor([[1] * len(ids), [1] * len(short) + [0] * (len(ids) - len(short))])
        batch_tokens = image_tokens.repeat(2, 1, 1)
        batch_joint = torch.cat([batch_tokens, model.get_input_embeddings()(batch_ids)], dim=1)
        full_mask = torch.cat([torch.ones(2, batch_tokens.shape[1], dtype=torch.long), text_mask], dim=1)
        batch_encoded = model.language_model.encoder(
            inputs_embeds=batch_joint, attention_mask=full_mask
        ).last_hidden_state

    # Gradients of a fixed linear read-out of the encoder output w.r.t. a spread of weights,
    # for checking the Rust backward pass (conv, depthwise conv, both attentions, norms, tables).
    grad_names = [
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
    model.zero_grad()
    out = model.language_model.encoder(
        inputs_embeds=torch.cat(
            [model.multi_modal_projector(model.vision_tower(pixels)), model.get_input_embeddings()(input_ids)],
            dim=1,
        )
    ).last_hidden_state
    readout = torch.sin(torch.arange(out.numel(), dtype=torch.float32) * 0.1).reshape(out.shape)
    (out * readout).sum().backward()
    native = {}
    for k, p in model.named_parameters():
        if p.grad is not None:
            native[k] = p.grad
    grads = {k: v for k, v in microsoft_state(native).items() if k in grad_names}
    assert sorted(grads) == sorted(grad_names), sorted(set(grad_names) - set(grads))

    io = {
        "image_rgb8": torch.from_numpy(image.copy()),
        "pixel_values": pixels.contiguous(),
        "input_ids": input_ids.to(torch.int64),
        "vision_features": features.permute(0, 2, 3, 1).contiguous(),
        "image_tokens": image_tokens.contiguous(),
        "text_embeds": text_embeds.contiguous(),
        "encoder_output": encoded.contiguous(),
        "batch_input_ids": batch_ids.to(torch.int64),
        "batch_text_mask": text_mask.to(torch.int64),
        "batch_encoder_output": batch_encoded.contiguous(),
    }
    io.update({f"grad.{k}": v.contiguous() for k, v in grads.items()})
    save_file(io, os.path.join(out_dir, "florence2_tiny_io.safetensors"))
    meta = {
        "instruction": INSTRUCTION,
        "short_instruction": SHORT_INSTRUCTION,
        "input_ids": ids,
        "image_height": h,
        "image_width": w,
        "seed": SEED,
        "torch": torch.__version__,
        "transformers": __import__("transformers").__version__,
    }
    with open(os.path.join(out_dir, "florence2_tiny_io.json"), "w") as f:
        json.dump(meta, f, indent=1)
        f.write("\n")
    with open(os.path.join(out_dir, "florence2_names.json"), "w") as f:
        json.dump(names_fixture(), f, indent=0, sort_keys=True)
        f.write("\n")
    for k, v in io.items():
        print(f"{k:16} {tuple(v.shape)} {v.dtype}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "model/tests/fixtures")
