"""An OpenAI-compatible chat-completions client for VoxPoser's language-model programs, with the
official prompt layout and a response cache.

Any server that answers ``POST {base_url}/chat/completions`` the way OpenAI's API does (vLLM,
llama.cpp's server, Ollama, a hosted API) can write the programs. The request is the one the
official VoxPoser code (VoxAct-B's ``peract/voxposer/LMP.py``, chat models) sends: a system
message, the prompt's examples as the first user message, a fixed assistant reply, then the
query (with the ``objects = [...]`` context line moved in front of it); the paper's sampling
settings (temperature 0, 512 tokens, the prompt's stop strings). The reply's code fences and the
word ``python`` are stripped, as officially.

Every response is cached under the SHA-256 of its request (model, messages, sampling settings),
one JSON file each, so a rerun asks the server nothing and gets the same programs. The API key is
read from an environment variable only (never from a config, which records would keep).
"""
from __future__ import annotations

import hashlib
import json
import os
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from methods.config import ConfigError

__all__ = ["ChatError", "ChatEndpoint", "ResponseCache", "build_messages", "SYSTEM_MESSAGE", "ASSISTANT_REPLY"]

SYSTEM_MESSAGE = ("You are a helpful assistant that pays attention to the user's instructions and writes good python "
                  "code for operating a robot arm in a tabletop environment.")
_INTRO = ("I would like you to help me write Python code to control a robot arm operating in a tabletop environment. "
          "Please complete the code every time when I give you new query. Pay attention to appeared patterns in the "
          "given context code. Be thorough and thoughtful in your code. Do not include any import statement. Do not "
          "repeat my question. Do not provide any text explanation (comment in code is okay). I will first give you "
          "the context of the code below:\n\n```\n{context}\n```\n\nNote that x is back to front, y is left to right, "
          "and z is bottom to up.")
ASSISTANT_REPLY = "Got it. I will complete what you give me next."


class ChatError(RuntimeError):
    """The endpoint did not answer with a completion (the message says why)."""


def build_messages(prompt: str) -> list[dict]:
    """The official chat layout of a completion-style ``prompt`` (examples, then ``# Query: ...``).

    As the official code does it: the text before the last ``# Query:`` becomes the context (the
    examples' own ``# Query:`` markers are dropped in the split-and-join), and where the context
    ends with an ``objects = [...]`` line (the official check: the wrapped message's fourth line
    from the end), that line moves from the context to the query."""
    parts = prompt.split("# Query:")
    query = "# Query:" + parts[-1]
    context = "".join(parts[:-1]).strip()
    lines = context.split("\n")
    if lines[-1].startswith("objects = ["):
        context = "\n".join(lines[:-1])
        query = lines[-1].strip() + "\n" + query
    return [{"role": "system", "content": SYSTEM_MESSAGE},
            {"role": "user", "content": _INTRO.format(context=context)},
            {"role": "assistant", "content": ASSISTANT_REPLY},
            {"role": "user", "content": query}]


def _clean(text: str) -> str:
    return text.replace("```", "").replace("python", "").strip()


class ResponseCache:
    """Responses by request hash, one JSON file each (written atomically)."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    @staticmethod
    def key(request: dict) -> str:
        return hashlib.sha256(json.dumps(request, sort_keys=True).encode()).hexdigest()

    def get(self, request: dict) -> str | None:
        p = self.root / f"{self.key(request)}.json"
        if not p.is_file():
            return None
        try:
            return str(json.loads(p.read_text())["response"])
        except (ValueError, KeyError):
            return None

    def put(self, request: dict, response: str) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        p = self.root / f"{self.key(request)}.json"
        tmp = p.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"request": request, "response": response}, indent=1))
        os.replace(tmp, p)


@dataclass
class ChatEndpoint:
    """One model behind an OpenAI-compatible ``base_url`` (e.g. ``http://127.0.0.1:8000/v1``)."""
    base_url: str
    model: str
    api_key_env: str = "OPENAI_API_KEY"
    timeout_s: float = 120.0
    retries: int = 1
    cache: ResponseCache | None = None
    requests: int = 0          # HTTP requests made (cache misses)
    cache_hits: int = 0

    def __post_init__(self):
        if not str(self.base_url).startswith(("http://", "https://")):
            raise ConfigError(f"lmp_base_url: an http(s) URL, got {self.base_url!r}")
        if not self.model:
            raise ConfigError("lmp_model: the endpoint's model name is required for lmp: openai")

    def complete(self, prompt: str, *, stop: list[str], temperature: float = 0.0, max_tokens: int = 512) -> str:
        """The cleaned reply to ``prompt`` (from the cache when it holds the same request)."""
        request = {"model": self.model, "messages": build_messages(prompt), "temperature": temperature,
                   "max_tokens": max_tokens, "stop": list(stop)}
        if self.cache is not None:
            hit = self.cache.get(request)
            if hit is not None:
                self.cache_hits += 1
                return hit
        text = _clean(self._post(request))
        if self.cache is not None:
            self.cache.put(request, text)
        return text

    def _post(self, request: dict) -> str:
        url = self.base_url.rstrip("/") + "/chat/completions"
        headers = {"Content-Type": "application/json"}
        key = os.environ.get(self.api_key_env, "")
        if key:
            headers["Authorization"] = f"Bearer {key}"
        body = json.dumps(request).encode()
        last = ""
        for attempt in range(self.retries + 1):
            self.requests += 1
            try:
                req = urllib.request.Request(url, data=body, headers=headers, method="POST")
                with urllib.request.urlopen(req, timeout=self.timeout_s) as r:
                    raw = r.read(16 << 20)
                reply = json.loads(raw)
                content = reply["choices"][0]["message"]["content"]
                if not isinstance(content, str):
                    raise ChatError(f"{url}: the completion's content is not text")
                return content
            except urllib.error.HTTPError as e:
                last = f"{url}: HTTP {e.code}"
            except (urllib.error.URLError, OSError) as e:
                last = f"{url}: {getattr(e, 'reason', e)}"
            except (ValueError, KeyError, IndexError, TypeError):
                raise ChatError(f"{url}: the reply is not a chat completion") from None
            if attempt < self.retries:
                time.sleep(1.0)
        raise ChatError(last)
