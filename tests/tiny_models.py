"""Tiny, randomly initialised models in the real on-disk formats, built once
per test session: a YOLO from ultralytics' own yolo11n.yaml saved as a .pt
(``YOLO(path)`` loads it as any downloaded weights), and a small Depth
Anything V2 saved with ``save_pretrained`` beside its image processor.
"""

from __future__ import annotations

import os
from pathlib import Path

NAMES = ["chair", "table", "bed", "potted plant", "person", "sofa"]

_cache: dict[str, Path] = {}


def _offline(root: Path) -> None:
    os.environ.setdefault("YOLO_CONFIG_DIR", str(root / "ultralytics"))
    os.environ["YOLO_OFFLINE"] = "1"
    os.environ["YOLO_AUTOINSTALL"] = "0"
    os.environ["HF_HUB_OFFLINE"] = "1"


def yolo(root: Path, confident: bool = False) -> Path:
    """yolo11n.yaml with random weights. ``confident``: the class-0 bias of the
    coarsest detection level is raised, so random weights still give a few
    boxes of class 0 above conf 0.25 (the tracker then has something to track)."""
    key = f"yolo-{confident}"
    if key in _cache:
        return _cache[key]
    _offline(root)
    import torch
    from ultralytics import YOLO

    torch.manual_seed(0)
    model = YOLO("yolo11n.yaml")
    names = NAMES + [f"class{i}" for i in range(len(NAMES), 80)]
    model.model.names = {i: n for i, n in enumerate(names)}
    if confident:
        head = model.model.model[-1]
        with torch.no_grad():
            for level, seq in enumerate(head.cv3):
                seq[-1].bias.fill_(-12.0)
                if level == len(head.cv3) - 1:
                    seq[-1].bias[0] = 6.0
    path = root / f"tiny-yolo11n{'-confident' if confident else ''}.pt"
    model.save(str(path))
    _cache[key] = path
    return path


def depth_anything(root: Path, head: str = "relative") -> Path:
    """A tiny Depth Anything V2 saved in the real format; ``head`` "metric" gives
    one whose head outputs metres (sigmoid x max_depth), as the shipped one does."""
    key = f"depth-{head}"
    if key in _cache:
        return _cache[key]
    _offline(root)
    import torch
    from transformers import (
        DepthAnythingConfig,
        DepthAnythingForDepthEstimation,
        Dinov2Config,
        DPTImageProcessor,
    )

    torch.manual_seed(0)
    backbone = Dinov2Config(
        hidden_size=32,
        num_hidden_layers=4,
        num_attention_heads=2,
        intermediate_size=64,
        patch_size=14,
        image_size=518,
        out_features=["stage1", "stage2", "stage3", "stage4"],
        reshape_hidden_states=False,
        initializer_range=0.2,
    )
    cfg = DepthAnythingConfig(
        backbone_config=backbone,
        reassemble_hidden_size=32,
        neck_hidden_sizes=[8, 16, 32, 32],
        fusion_hidden_size=16,
        head_hidden_size=8,
        patch_size=14,
        depth_estimation_type=head,
        max_depth=20,
        # The default 0.02 leaves a random map flat to 1e-7; 0.2 gives it a range, as a
        # trained model's has, so normalisation and the ToF fit see real structure.
        initializer_range=0.2,
    )
    model = DepthAnythingForDepthEstimation(cfg).eval()
    # The preprocessing of depth-anything/Depth-Anything-V2-Small-hf.
    proc = DPTImageProcessor(
        do_resize=True,
        size={"height": 518, "width": 518},
        keep_aspect_ratio=True,
        ensure_multiple_of=14,
        resample=3,
        do_rescale=True,
        rescale_factor=1 / 255,
        do_normalize=True,
        image_mean=[0.485, 0.456, 0.406],
        image_std=[0.229, 0.224, 0.225],
        do_pad=False,
    )
    path = root / ("tiny-depth-anything" if head == "relative" else f"tiny-depth-anything-{head}")
    model.save_pretrained(str(path))
    proc.save_pretrained(str(path))
    _cache[key] = path
    return path


# SmolVLM-500M-Instruct's chat template (the image part is the mtmd media marker the
# llama-cpp-python handler puts in a text part).
SMOLVLM_TEMPLATE = (
    "<|im_start|>{% for message in messages %}{{message['role'] | capitalize}}"
    "{% if message['content'][0]['type'] == 'image' %}{{':'}}{% else %}{{': '}}{% endif %}"
    "{% for line in message['content'] %}{% if line['type'] == 'text' %}{{line['text']}}"
    "{% elif line['type'] == 'image' %}{{ '<image>' }}{% endif %}{% endfor %}<end_of_utterance>\n{% endfor %}"
    "{% if add_generation_prompt %}{{ 'Assistant:' }}{% endif %}"
)


def _smolvlm_text(path: Path, n_embd: int, seed: int) -> None:
    """A tiny llama-architecture text model with SmolVLM's image tokens in its vocabulary
    (mtmd looks ``<fake_token_around_image>``, ``<global-img>`` and the line breaks up by
    their text) and SmolVLM's chat template."""
    import gguf
    import numpy as np

    rng = np.random.default_rng(seed)
    specials = ["<unk>", "<s>", "<end_of_utterance>", "<|im_start|>", "<fake_token_around_image>",
                "<global-img>", "<image>"]
    tokens = [s.encode() for s in specials]
    types = [gguf.TokenType.UNKNOWN] + [gguf.TokenType.CONTROL] * 3 + [gguf.TokenType.USER_DEFINED] * 3
    for b in range(256):
        tokens.append(f"<0x{b:02X}>".encode())
        types.append(gguf.TokenType.BYTE)
    for piece in ["\u2581", "\n\n"] + [chr(c) for c in range(33, 127)]:
        tokens.append(piece.encode())
        types.append(gguf.TokenType.NORMAL)
    n_vocab, n_ff, n_head = len(tokens), 2 * n_embd, 2
    w = gguf.GGUFWriter(str(path), "llama")
    w.add_name("dronesem-tiny-smolvlm")
    w.add_context_length(2048)
    w.add_embedding_length(n_embd)
    w.add_block_count(1)
    w.add_feed_forward_length(n_ff)
    w.add_head_count(n_head)
    w.add_head_count_kv(n_head)
    w.add_rope_dimension_count(n_embd // n_head)
    w.add_layer_norm_rms_eps(1e-5)
    w.add_vocab_size(n_vocab)
    w.add_file_type(gguf.LlamaFileType.ALL_F32)
    w.add_tokenizer_model("llama")
    w.add_token_list(tokens)
    w.add_token_scores([0.0] * n_vocab)
    w.add_token_types(types)
    w.add_bos_token_id(1)
    w.add_eos_token_id(2)
    w.add_unk_token_id(0)
    w.add_add_bos_token(False)
    w.add_add_space_prefix(False)
    w.add_chat_template(SMOLVLM_TEMPLATE)

    def t(name, *shape, ones=False):
        w.add_tensor(name, np.ones(shape, np.float32) if ones else (rng.standard_normal(shape) * 0.2).astype(np.float32))

    t("token_embd.weight", n_vocab, n_embd)
    t("output_norm.weight", n_embd, ones=True)
    t("output.weight", n_vocab, n_embd)
    t("blk.0.attn_norm.weight", n_embd, ones=True)
    for k in ("attn_q", "attn_k", "attn_v", "attn_output"):
        t(f"blk.0.{k}.weight", n_embd, n_embd)
    t("blk.0.ffn_norm.weight", n_embd, ones=True)
    t("blk.0.ffn_gate.weight", n_ff, n_embd)
    t("blk.0.ffn_up.weight", n_ff, n_embd)
    t("blk.0.ffn_down.weight", n_embd, n_ff)
    w.write_header_to_file()
    w.write_kv_data_to_file()
    w.write_tensors_to_file()
    w.close()


def _smolvlm_mmproj(path: Path, text_embd: int, seed: int, n_embd: int = 32, image_size: int = 32,
                    patch: int = 8, scale: int = 2) -> None:
    """SmolVLM's image projector in llama.cpp's mmproj format (projector type idefics3:
    a SigLIP ViT, pixel shuffle by ``scale``, one linear layer), tiny and random."""
    import gguf
    import numpy as np

    rng = np.random.default_rng(seed)
    w = gguf.GGUFWriter(str(path), "clip")
    w.add_string("general.name", "dronesem-tiny-smolvlm-mmproj")
    w.add_bool("clip.has_vision_encoder", True)
    w.add_string("clip.projector_type", "idefics3")
    w.add_uint32("clip.vision.image_size", image_size)
    w.add_uint32("clip.vision.preproc_image_size", image_size)
    w.add_uint32("clip.vision.patch_size", patch)
    w.add_uint32("clip.vision.embedding_length", n_embd)
    w.add_uint32("clip.vision.feed_forward_length", 2 * n_embd)
    w.add_uint32("clip.vision.block_count", 1)
    w.add_uint32("clip.vision.projection_dim", text_embd)
    w.add_uint32("clip.vision.attention.head_count", 2)
    w.add_float32("clip.vision.attention.layer_norm_epsilon", 1e-6)
    w.add_array("clip.vision.image_mean", [0.5, 0.5, 0.5])
    w.add_array("clip.vision.image_std", [0.5, 0.5, 0.5])
    w.add_uint32("clip.vision.projector.scale_factor", scale)
    w.add_bool("clip.use_gelu", True)

    def t(name, *shape, fill=None):
        a = np.full(shape, fill, np.float32) if fill is not None else (rng.standard_normal(shape) * 0.2).astype(np.float32)
        w.add_tensor(name, a)

    t("v.patch_embd.weight", n_embd, 3, patch, patch)
    t("v.patch_embd.bias", n_embd, fill=0.0)
    t("v.position_embd.weight", (image_size // patch) ** 2, n_embd)
    for nm in ("ln1", "ln2"):
        t(f"v.blk.0.{nm}.weight", n_embd, fill=1.0)
        t(f"v.blk.0.{nm}.bias", n_embd, fill=0.0)
    for nm in ("attn_q", "attn_k", "attn_v", "attn_out"):
        t(f"v.blk.0.{nm}.weight", n_embd, n_embd)
        t(f"v.blk.0.{nm}.bias", n_embd, fill=0.0)
    t("v.blk.0.ffn_up.weight", 2 * n_embd, n_embd)
    t("v.blk.0.ffn_up.bias", 2 * n_embd, fill=0.0)
    t("v.blk.0.ffn_down.weight", n_embd, 2 * n_embd)
    t("v.blk.0.ffn_down.bias", n_embd, fill=0.0)
    t("v.post_ln.weight", n_embd, fill=1.0)
    t("v.post_ln.bias", n_embd, fill=0.0)
    t("mm.model.fc.weight", text_embd, n_embd * scale * scale)
    w.write_header_to_file()
    w.write_kv_data_to_file()
    w.write_tensors_to_file()
    w.close()


def smolvlm(root: Path) -> tuple[Path, Path]:
    """A tiny random SmolVLM in the files the vlm process loads: the text model GGUF
    and its mmproj GGUF (llama.cpp's formats)."""
    if "smolvlm" in _cache:
        return _cache["smolvlm"]
    model, mmproj = root / "tiny-smolvlm.gguf", root / "mmproj-tiny-smolvlm.gguf"
    _smolvlm_text(model, 32, 0)
    _smolvlm_mmproj(mmproj, 32, 1)
    _cache["smolvlm"] = (model, mmproj)
    return model, mmproj


def surface_net(root: Path) -> Path:
    """A tiny surface U-Net (perception/surface_net.py) with random weights, saved in
    the file format the depth process loads."""
    if "surface" in _cache and _cache["surface"].is_file():
        return _cache["surface"]
    import torch

    from dronesem.perception import surface_net as sn

    torch.manual_seed(0)
    widths = (4, 8)
    path = root / "tiny-surface-unet.pt"
    net = sn.build(widths).eval()
    with torch.no_grad():  # floor or wall everywhere (which one from the random weights): geometry to do
        net.head.bias.fill_(-20.0)
        net.head.bias[1] = net.head.bias[3] = 0.0
    sn.save(net, path, widths=widths)
    _cache["surface"] = path
    return path
