"""Write a tiny llama-architecture GGUF with random weights and a character
vocabulary, small enough to build in a test (a few hundred KB) and real enough
for llama.cpp to load, tokenize, chat-format and generate from. Used by the
tests and by ``bench/decision.py --tiny`` to exercise the exact code path of
the real model without its weights."""

from __future__ import annotations

from pathlib import Path

import numpy as np

CHATML = (
    "{% for message in messages %}{{'<|im_start|>' + message['role'] + '\n' + message['content']"
    " + '<|im_end|>' + '\n'}}{% endfor %}{% if add_generation_prompt %}{{ '<|im_start|>assistant\n' }}{% endif %}"
)


def write_tiny_llama(path: str | Path, *, n_embd: int = 32, n_layer: int = 1, n_head: int = 2,
                     n_ff: int = 64, n_ctx: int = 4096, seed: int = 0) -> Path:
    import gguf

    path = Path(path)
    rng = np.random.default_rng(seed)
    # SentencePiece-style vocabulary: specials, 256 byte-fallback pieces, every printable
    # ASCII character as its own piece (so digits, '-' and '.' are single tokens).
    tokens: list[bytes] = [b"<unk>", b"<s>", b"</s>", b"<|im_start|>", b"<|im_end|>"]
    types = [gguf.TokenType.UNKNOWN, gguf.TokenType.CONTROL, gguf.TokenType.CONTROL,
             gguf.TokenType.CONTROL, gguf.TokenType.CONTROL]
    for b in range(256):
        tokens.append(f"<0x{b:02X}>".encode())
        types.append(gguf.TokenType.BYTE)
    tokens.append("\u2581".encode())  # the SentencePiece space
    types.append(gguf.TokenType.NORMAL)
    for c in range(33, 127):
        tokens.append(bytes([c]))
        types.append(gguf.TokenType.NORMAL)
    scores = [0.0] * len(tokens)
    n_vocab = len(tokens)

    w = gguf.GGUFWriter(str(path), "llama")
    w.add_name("dronesem-tiny-llama")
    w.add_context_length(n_ctx)
    w.add_embedding_length(n_embd)
    w.add_block_count(n_layer)
    w.add_feed_forward_length(n_ff)
    w.add_head_count(n_head)
    w.add_head_count_kv(n_head)
    w.add_rope_dimension_count(n_embd // n_head)
    w.add_layer_norm_rms_eps(1e-5)
    w.add_vocab_size(n_vocab)
    w.add_file_type(gguf.LlamaFileType.ALL_F32)
    w.add_tokenizer_model("llama")
    w.add_token_list(tokens)
    w.add_token_scores(scores)
    w.add_token_types(types)
    w.add_bos_token_id(1)
    w.add_eos_token_id(2)
    w.add_unk_token_id(0)
    w.add_add_bos_token(True)
    w.add_add_space_prefix(False)
    w.add_chat_template(CHATML)

    def t(name: str, *shape: int, scale: float = 0.2, ones: bool = False) -> None:
        a = np.ones(shape, np.float32) if ones else (rng.standard_normal(shape) * scale).astype(np.float32)
        w.add_tensor(name, a)

    t("token_embd.weight", n_vocab, n_embd)
    t("output_norm.weight", n_embd, ones=True)
    t("output.weight", n_vocab, n_embd)
    for i in range(n_layer):
        p = f"blk.{i}."
        t(p + "attn_norm.weight", n_embd, ones=True)
        t(p + "attn_q.weight", n_embd, n_embd)
        t(p + "attn_k.weight", n_embd, n_embd)
        t(p + "attn_v.weight", n_embd, n_embd)
        t(p + "attn_output.weight", n_embd, n_embd)
        t(p + "ffn_norm.weight", n_embd, ones=True)
        t(p + "ffn_gate.weight", n_ff, n_embd)
        t(p + "ffn_up.weight", n_ff, n_embd)
        t(p + "ffn_down.weight", n_embd, n_ff)
    w.write_header_to_file()
    w.write_kv_data_to_file()
    w.write_tensors_to_file()
    w.close()
    return path


def write_tiny_lora(path: str | Path, *, n_embd: int = 32, n_layer: int = 1, r: int = 2, alpha: float = 4.0,
                    seed: int = 0) -> Path:
    """A LoRA adapter for ``write_tiny_llama``'s model in llama.cpp's adapter
    GGUF format (what convert_lora_to_gguf.py writes): random A and B on
    attn_q and attn_v of every layer."""
    import gguf

    path = Path(path)
    rng = np.random.default_rng(seed)
    w = gguf.GGUFWriter(str(path), "llama")
    w.add_string("general.type", "adapter")
    w.add_string("adapter.type", "lora")
    w.add_float32("adapter.lora.alpha", float(alpha))
    for i in range(n_layer):
        for t in ("attn_q", "attn_v"):
            w.add_tensor(f"blk.{i}.{t}.weight.lora_a", rng.normal(0, 0.1, (r, n_embd)).astype(np.float32))
            w.add_tensor(f"blk.{i}.{t}.weight.lora_b", rng.normal(0, 0.1, (n_embd, r)).astype(np.float32))
    w.write_header_to_file()
    w.write_kv_data_to_file()
    w.write_tensors_to_file()
    w.close()
    return path
