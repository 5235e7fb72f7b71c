"""A committed llama.cpp LoRA adapter read back into a trainable peft adapter
(``finetune_llm.py --init X.gguf``): the same model as the one exported."""

from __future__ import annotations

import numpy as np
import pytest

from dronesem.decide.llm.tiny_gguf import write_tiny_lora
from dronesem.evaluation.lora_gguf import AdapterError, peft_from_lora_gguf, read_lora_gguf


def _permute(w, n_head):
    """llama.cpp's rotary layout of a q/k projection's rows (convert_hf_to_gguf's permute)."""
    return w.reshape(n_head, 2, w.shape[0] // n_head // 2, *w.shape[1:]).swapaxes(1, 2).reshape(w.shape)


def _tiny_llama(seed=0):
    import torch
    from transformers import LlamaConfig, LlamaForCausalLM

    torch.manual_seed(seed)
    return LlamaForCausalLM(LlamaConfig(vocab_size=40, hidden_size=16, intermediate_size=32, num_hidden_layers=2,
                                        num_attention_heads=4, num_key_value_heads=2)).eval()


def _export_like_llama_cpp(model, path, alpha):
    """What convert_lora_to_gguf.py writes for a peft model: lora_a (r, in) and
    lora_b (out, r) per projection, q and k rows in llama.cpp's layout."""
    import gguf

    cfg = model.config
    heads = {"q_proj": cfg.num_attention_heads, "k_proj": cfg.num_key_value_heads}
    names = {"q_proj": "attn_q", "k_proj": "attn_k", "v_proj": "attn_v"}
    w = gguf.GGUFWriter(str(path), "llama")
    w.add_string("general.type", "adapter")
    w.add_string("adapter.type", "lora")
    w.add_float32("adapter.lora.alpha", float(alpha))
    for k, v in model.state_dict().items():
        if "lora_A" not in k:
            continue
        layer = int(k.split(".layers.")[1].split(".")[0])
        proj = k.split(".self_attn.")[1].split(".")[0]
        a = v.numpy()
        b = model.state_dict()[k.replace("lora_A", "lora_B")].numpy()
        if proj in heads:
            b = _permute(b, heads[proj])
        w.add_tensor(f"blk.{layer}.{names[proj]}.weight.lora_a", a.astype(np.float16))
        w.add_tensor(f"blk.{layer}.{names[proj]}.weight.lora_b", np.ascontiguousarray(b).astype(np.float16))
    w.write_header_to_file()
    w.write_kv_data_to_file()
    w.write_tensors_to_file()
    w.close()


def test_an_exported_adapter_comes_back_as_the_same_model(tmp_path):
    import torch
    from peft import LoraConfig, get_peft_model

    trained = get_peft_model(_tiny_llama(), LoraConfig(r=4, lora_alpha=8, lora_dropout=0.0, bias="none",
                                                       target_modules=["q_proj", "k_proj", "v_proj"],
                                                       task_type="CAUSAL_LM"))
    with torch.no_grad():
        for n, p in trained.named_parameters():
            if "lora_" in n:  # peft starts B at zero: give both matrices weight
                p.copy_(torch.randn_like(p) * 0.3)
    trained.eval()
    path = tmp_path / "nav-lora.gguf"
    _export_like_llama_cpp(trained, path, alpha=8)

    back = peft_from_lora_gguf(_tiny_llama(), path, dropout=0.0).eval()
    ids = torch.tensor([[1, 5, 9, 3, 22, 17, 8]])
    with torch.no_grad():
        want, got = trained(ids).logits, back(ids).logits
        plain = _tiny_llama()(ids).logits
    assert (want - plain).abs().max() > 1e-2  # the adapter changes the answer
    assert torch.allclose(got, want, atol=2e-3)  # f16 in the file
    trainable = [n for n, p in back.named_parameters() if p.requires_grad]
    assert trainable and all("lora_" in n for n in trainable)


def test_what_is_not_an_adapter_for_this_base_is_one_clear_error(tmp_path):
    wide = write_tiny_lora(tmp_path / "wide.gguf", n_embd=64, n_layer=2)
    with pytest.raises(AdapterError, match="wide.gguf: made for another model"):
        peft_from_lora_gguf(_tiny_llama(), wide)
    junk = tmp_path / "junk.gguf"
    junk.write_bytes(b"GGUF\x03\x00garbage")
    with pytest.raises(AdapterError, match="junk.gguf: not a readable GGUF"):
        read_lora_gguf(junk)
    tensors, alpha = read_lora_gguf(write_tiny_lora(tmp_path / "ok.gguf", r=2, alpha=4.0))
    assert alpha == 4.0 and tensors["blk.0.attn_q.lora_a"].shape == (2, 32)
    assert tensors["blk.0.attn_v.lora_b"].shape == (32, 2)
