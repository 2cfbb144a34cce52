"""The ``transformers`` language-model backend: a local causal LM saved with ``save_pretrained``.

``llm.transformers.model_dir`` is a folder holding both the tokenizer and the model (e.g. a downloaded
Qwen2.5-0.5B-Instruct or any GPT-2-style model). Chat models are prompted through the tokenizer's chat template;
others get ``system + prompt`` as plain text. Sampling is seeded per call without touching global RNG state.
"""
from __future__ import annotations

import importlib.util
import threading
from pathlib import Path

from textures.llm import LLM_BACKENDS, LLMError

_EXTRA = "pip install -e '.[llm]'"


def _import_transformers():
    try:
        import torch
        import transformers
    except ImportError as exc:
        raise ImportError(f"the 'transformers' language-model backend needs transformers and torch: {_EXTRA}") from exc
    return torch, transformers


@LLM_BACKENDS.register("transformers")
class TransformersLLM:
    """Sampling with temperature/top-p; ``max_new_tokens`` bounds the answer length (tokens)."""

    name = "transformers"

    def __init__(self, model_dir: str | Path, max_new_tokens: int = 80, temperature: float = 0.9,
                 top_p: float = 0.95, device: str = "cpu", dtype: str = "float32") -> None:
        if not model_dir:
            raise ValueError("llm.transformers.model_dir is not set; expected a folder written by save_pretrained")
        self.model_dir = Path(model_dir)
        if not self.model_dir.is_dir():
            raise LLMError(f"llm.transformers.model_dir {self.model_dir} is not a folder")
        if importlib.util.find_spec("transformers") is None:   # fail early, naming the extra, without importing
            raise ImportError(f"the 'transformers' language-model backend needs transformers and torch: {_EXTRA}")
        self.model = self.model_dir.name
        self.device = device
        self.dtype = dtype
        self.max_new_tokens = int(max_new_tokens)
        self.temperature = float(temperature)
        self.top_p = float(top_p)
        self._loaded = None               # (tokenizer, model), loaded on the first call: a run that finds
        self._lock = threading.Lock()     # every answer in the cache never loads the weights

    def _load(self):
        with self._lock:
            if self._loaded is None:
                torch, transformers = _import_transformers()
                try:
                    tok = transformers.AutoTokenizer.from_pretrained(str(self.model_dir), local_files_only=True)
                    lm = transformers.AutoModelForCausalLM.from_pretrained(
                        str(self.model_dir), local_files_only=True, torch_dtype=getattr(torch, self.dtype))
                except (OSError, ValueError) as exc:
                    raise LLMError(f"cannot load a causal LM + tokenizer from {self.model_dir}: {exc}") from exc
                self._loaded = (tok, lm.to(self.device).eval())
            return self._loaded

    @classmethod
    def from_config(cls, cfg: dict) -> "TransformersLLM":
        keys = ("model_dir", "max_new_tokens", "temperature", "top_p", "device", "dtype")
        return cls(**{k: cfg[k] for k in keys if k in cfg})

    @staticmethod
    def _prompt_ids(tok, prompt: str, system: str):
        if getattr(tok, "chat_template", None):
            messages = ([{"role": "system", "content": system}] if system else []) + \
                       [{"role": "user", "content": prompt}]
            return tok.apply_chat_template(messages, add_generation_prompt=True, return_tensors="pt")
        text = f"{system}\n\n{prompt}\n" if system else prompt + "\n"
        return tok(text, return_tensors="pt").input_ids

    def complete(self, prompt: str, *, system: str = "", tag: str = "", seed: int = 0) -> str:
        import torch
        tok, lm = self._load()
        ids = self._prompt_ids(tok, prompt, system).to(self.device)
        pad = tok.pad_token_id if tok.pad_token_id is not None else tok.eos_token_id
        with self._lock, torch.random.fork_rng(devices=[] if self.device == "cpu" else None), torch.no_grad():
            torch.manual_seed(int(seed))
            out = lm.generate(ids, attention_mask=torch.ones_like(ids), do_sample=True,
                              temperature=self.temperature, top_p=self.top_p,
                              max_new_tokens=self.max_new_tokens, pad_token_id=pad)
        return tok.decode(out[0, ids.shape[1]:], skip_special_tokens=True)
