"""Language-model backends (template, openai against a local HTTP server), the answer cache and validation."""
from __future__ import annotations

import json
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from textures import AnswerCache, LLMError, build_llm, describe, load_config, parse_description
from textures.llm_template import family_of, template_description

CFG = load_config()
LEVEL1 = CFG.prompts.level1.appearance
VALIDATION = dict(CFG.llm.validation)


# --- template backend ---------------------------------------------------------------------------------------------

def test_template_backend_is_deterministic_and_varied():
    llm = build_llm("template", {})
    a = [llm.complete("p", tag="coffee_mug", seed=s) for s in range(6)]
    b = [llm.complete("ignored", tag="coffee_mug", seed=s) for s in range(6)]
    assert a == b
    assert len(set(a)) == 6
    assert all("coffee mug" in t for t in a)
    assert llm.complete("p", tag="hammer", seed=0) != llm.complete("p", tag="coffee_mug", seed=0)


def test_family_lookup():
    assert family_of("coffee_mug") == "kitchenware"
    assert family_of("cereal box") == "container"
    assert family_of("Mugs") == "kitchenware"
    assert family_of("screwdriver") == "tool"
    assert family_of("zorblax") == "generic"


@pytest.mark.parametrize("tag", ["mug", "box", "can", "hammer", "toy_car", "sneaker", "ball", "zorblax"])
def test_template_descriptions_parse_back(tag):
    """Every word the template writes is one the procedural parser reads: a material and a colour each time."""
    for seed in range(25):
        text = template_description(tag, seed)
        app = parse_description(text)
        assert app.material_found, text
        assert len(app.colours) >= 1, text


# --- openai backend against a local server ------------------------------------------------------------------------

class _Server:
    """A tiny OpenAI-compatible server: answers queued (status, content) pairs, records every request body."""

    def __init__(self, replies):
        self.replies = list(replies)
        self.requests: list[dict] = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                server.requests.append({"path": self.path, "body": body,
                                        "auth": self.headers.get("Authorization")})
                status, content = server.replies.pop(0) if server.replies else (200, "plain grey plastic")
                payload = (json.dumps({"choices": [{"message": {"role": "assistant", "content": content}}]})
                           if status == 200 else json.dumps({"error": content})).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)

            def log_message(self, *args):
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()


def _openai(url, **kw):
    cfg = {"base_url": url, "model": "tiny-test", "api_key_env": "FPSYNTH_TEST_KEY", "timeout_s": 2.0,
           "retries": 2, "backoff_s": 0.01}
    cfg.update(kw)
    return build_llm("openai", cfg)


def test_openai_backend_request_and_answer(monkeypatch):
    monkeypatch.setenv("FPSYNTH_TEST_KEY", "sk-test")
    with _Server([(200, "A matte black ceramic mug with white dots.")]) as srv:
        llm = _openai(srv.url)
        out = llm.complete("describe a mug", system="be brief", tag="mug", seed=7)
    assert out == "A matte black ceramic mug with white dots."
    (req,) = srv.requests
    assert req["path"] == "/v1/chat/completions"
    assert req["auth"] == "Bearer sk-test"
    assert req["body"]["model"] == "tiny-test"
    assert req["body"]["seed"] == 7
    assert req["body"]["messages"] == [{"role": "system", "content": "be brief"},
                                       {"role": "user", "content": "describe a mug"}]


def test_openai_retries_500_then_succeeds(monkeypatch):
    monkeypatch.delenv("FPSYNTH_TEST_KEY", raising=False)
    waits: list[float] = []
    with _Server([(500, "overloaded"), (200, "A red tin can with a white label.")]) as srv:
        llm = _openai(srv.url, backoff_s=0.5)
        llm._sleep = waits.append     # record the backoff instead of sleeping
        out = llm.complete("p", tag="can", seed=0)
    assert out == "A red tin can with a white label."
    assert len(srv.requests) == 2 and llm.calls == 2
    assert srv.requests[0]["auth"] is None          # no key in the environment: no Authorization header
    assert waits == [0.5]


def test_openai_client_error_is_not_retried():
    with _Server([(400, "bad model")]) as srv:
        llm = _openai(srv.url)
        with pytest.raises(LLMError, match="HTTP 400"):
            llm.complete("p", tag="can", seed=0)
    assert len(srv.requests) == 1


def test_openai_unreachable_names_the_url():
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()                     # nothing listens on this port now
    url = f"http://127.0.0.1:{port}/v1"
    llm = _openai(url, timeout_s=0.5, retries=2, backoff_s=0.01)
    t0 = time.perf_counter()
    with pytest.raises(LLMError) as err:
        llm.complete("p", tag="can", seed=0)
    assert f"{url}/chat/completions" in str(err.value) and "3 attempts" in str(err.value)
    assert llm.calls == 3
    assert time.perf_counter() - t0 < 5.0


def test_openai_needs_key_for_api_openai_com(monkeypatch):
    monkeypatch.delenv("FPSYNTH_TEST_KEY", raising=False)
    llm = _openai("https://api.openai.com/v1")
    with pytest.raises(LLMError, match="FPSYNTH_TEST_KEY"):
        llm.complete("p", tag="mug", seed=0)


# --- cache and validation -----------------------------------------------------------------------------------------

class CountingLLM:
    name, model = "fake", "fake-1"

    def __init__(self, answer):
        self.answer, self.calls = answer, 0

    def complete(self, prompt, *, system="", tag="", seed=0):
        self.calls += 1
        return self.answer(tag, seed) if callable(self.answer) else self.answer


def test_cache_hits_on_rerun_make_no_calls(tmp_path):
    with _Server([(200, f"A blue plastic box number {i}.") for i in range(3)]) as srv:
        cache = AnswerCache(tmp_path / "cache")
        first = [describe(_openai(srv.url), "box", s, template=LEVEL1, cache=cache) for s in range(3)]
        second = [describe(_openai(srv.url), "box", s, template=LEVEL1, cache=cache) for s in range(3)]
    assert len(srv.requests) == 3
    assert [d.text for d in first] == [d.text for d in second]
    assert not any(d.cached for d in first) and all(d.cached for d in second)
    # the key has every field: another template, tag or model is a miss
    llm = CountingLLM("A green glass jar with a cork lid.")
    describe(llm, "box", 0, template=LEVEL1, cache=cache)
    describe(llm, "box", 0, template=LEVEL1 + " Be brief.", cache=cache)
    describe(llm, "jar", 0, template=LEVEL1, cache=cache)
    describe(llm, "jar", 0, template=LEVEL1, cache=cache)
    assert llm.calls == 3


@pytest.mark.parametrize("answer, reason", [
    ("", "empty"),
    ("   \n ", "empty"),
    ("red " * 200, "too long"),
    ("I'm sorry, but I can't help with describing objects.", "refusal"),
    ("As an AI language model, I do not see objects.", "refusal"),
    ("I cannot do that.", "refusal"),
])
def test_malformed_answers_fall_back_to_template(tmp_path, answer, reason):
    llm = CountingLLM(answer)
    d = describe(llm, "mug", 3, template=LEVEL1, cache=AnswerCache(tmp_path), validation=VALIDATION)
    assert d.fallback is not None and d.fallback.startswith(reason)
    assert d.text == template_description("mug", 3)
    assert d.raw == answer                                  # what the model said is kept for the record
    assert d.backend == "fake"


def test_good_answer_is_cleaned_not_replaced():
    llm = CountingLLM('  Description: "A brushed steel kettle with a black handle."  ')
    d = describe(llm, "kettle", 0, template=LEVEL1, validation=VALIDATION)
    assert d.fallback is None
    assert d.text == "A brushed steel kettle with a black handle."
    assert d.prompt == LEVEL1.replace("{tag}", "kettle")
