"""The ``openai`` language-model backend: any OpenAI-compatible ``POST {base_url}/chat/completions`` endpoint.

Works with api.openai.com and with local servers that speak the same protocol (vLLM, llama.cpp server, Ollama,
LM Studio): set ``llm.openai.base_url`` (e.g. ``http://127.0.0.1:8000/v1``) and ``llm.openai.model``. The API key
is read from the environment variable named by ``api_key_env``; when it is unset no Authorization header is sent
(local servers rarely need one). Uses only the standard library (urllib).
"""
from __future__ import annotations

import json
import os
import socket
import time
import urllib.error
import urllib.request
from typing import Callable

from textures.llm import LLM_BACKENDS, LLMError

RETRY_STATUS = {408, 409, 425, 429, 500, 502, 503, 504}


@LLM_BACKENDS.register("openai")
class OpenAIChatLLM:
    """Chat completions with a per-request timeout (s) and ``retries`` extra attempts with exponential backoff."""

    name = "openai"

    def __init__(self, base_url: str, model: str, api_key_env: str | None = "OPENAI_API_KEY",
                 temperature: float = 0.9, max_tokens: int = 120, timeout_s: float = 30.0, retries: int = 3,
                 backoff_s: float = 1.0, sleep: Callable[[float], None] = time.sleep) -> None:
        if not base_url:
            raise ValueError("llm.openai.base_url is empty; expected e.g. https://api.openai.com/v1")
        if not model:
            raise ValueError("llm.openai.model is empty; expected the model name the server serves")
        self.base_url = base_url.rstrip("/")
        self.url = self.base_url + "/chat/completions"
        self.model = model
        self.api_key_env = api_key_env
        self.temperature = float(temperature)
        self.max_tokens = int(max_tokens)
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.backoff_s = float(backoff_s)
        self._sleep = sleep
        self.calls = 0   # HTTP attempts made (tests and summaries read it)

    @classmethod
    def from_config(cls, cfg: dict) -> "OpenAIChatLLM":
        keys = ("base_url", "model", "api_key_env", "temperature", "max_tokens", "timeout_s", "retries", "backoff_s")
        return cls(**{k: cfg[k] for k in keys if k in cfg})

    def _headers(self) -> dict[str, str]:
        headers = {"Content-Type": "application/json"}
        key = os.environ.get(self.api_key_env) if self.api_key_env else None
        if key:
            headers["Authorization"] = f"Bearer {key}"
        elif "api.openai.com" in self.base_url:
            raise LLMError(f"{self.url} needs an API key: set the environment variable {self.api_key_env!r} "
                           f"(llm.openai.api_key_env) or point llm.openai.base_url at a local server")
        return headers

    def complete(self, prompt: str, *, system: str = "", tag: str = "", seed: int = 0) -> str:
        messages = ([{"role": "system", "content": system}] if system else []) + [{"role": "user", "content": prompt}]
        body = json.dumps({"model": self.model, "messages": messages, "temperature": self.temperature,
                           "max_tokens": self.max_tokens, "seed": int(seed) % 2**31}).encode()
        headers = self._headers()
        last = ""
        for attempt in range(self.retries + 1):
            if attempt:
                self._sleep(self.backoff_s * 2 ** (attempt - 1))
            self.calls += 1
            request = urllib.request.Request(self.url, data=body, headers=headers, method="POST")
            try:
                with urllib.request.urlopen(request, timeout=self.timeout_s) as response:
                    payload = response.read()
            except urllib.error.HTTPError as exc:
                detail = exc.read()[:300].decode(errors="replace")
                last = f"HTTP {exc.code}: {detail}"
                if exc.code in RETRY_STATUS:
                    continue
                raise LLMError(f"{self.url} answered {last}") from exc
            except (urllib.error.URLError, socket.timeout, TimeoutError, ConnectionError) as exc:
                last = f"{type(exc).__name__}: {getattr(exc, 'reason', exc)}"
                continue
            return self._parse(payload)
        raise LLMError(f"OpenAI-compatible endpoint {self.url} unreachable or failing after "
                       f"{self.retries + 1} attempts (timeout {self.timeout_s} s); last error: {last}. "
                       f"Check llm.openai.base_url and that the server is running.")

    def _parse(self, payload: bytes) -> str:
        try:
            data = json.loads(payload)
            content = data["choices"][0]["message"]["content"]
        except (ValueError, KeyError, IndexError, TypeError) as exc:
            raise LLMError(f"{self.url} returned a response without choices[0].message.content: "
                           f"{payload[:200]!r}") from exc
        return "" if content is None else str(content)
