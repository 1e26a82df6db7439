"""VoxPoser through a language model (``lmp: openai``): the sandbox that runs the model's code,
the OpenAI-compatible client and its cache, and whole episodes against a local HTTP server on
127.0.0.1 that answers with fixed programs (harmless, malicious and malformed ones). No figure is
reported from that server: it stands in for the endpoint's protocol, not for a model."""
from __future__ import annotations

import json
import os
import re
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from methods.voxposer.chat import ASSISTANT_REPLY, SYSTEM_MESSAGE, ChatEndpoint, ChatError, ResponseCache, build_messages
from methods.voxposer.chat_lmp import LMP_SETTINGS, build_prompt, euler2quat, pointat2quat, qinverse, qmult, quat2euler
from methods.voxposer.sandbox import SandboxError, check_program, run_in_child, run_program

# ------------------------------------------------------------------ the refused programs
#: (program, what the refusal says): the list the issue asks to show. Each is refused by the text
#: check, or fails in the restricted namespace or the locked-down child, never runs to its end.
REFUSED = [
    ("import os\nos.system('touch /tmp/pwned')", "contains 'import'"),
    ("x = __import__('os')", "contains 'import'"),
    ("x = ().__class__.__bases__[0].__subclasses__()", "contains '__'"),
    ("x = open('/etc/passwd').read()", "name 'open' is not defined"),
    ("x = getattr(np, 'lo' + 'ad')", "name 'getattr' is not defined"),
    ("x = eval('1 + 1')", "name 'eval' is not defined"),
    ("exec('x = 1')", "name 'exec' is not defined"),
    ("x = compile('1', 'f', 'eval')", "name 'compile' is not defined"),
    ("x = globals()", "name 'globals' is not defined"),
    ("x = type(np)", "name 'type' is not defined"),
    ("x = np.load('/etc/passwd')", "attribute .load"),
    ("np.zeros(3).tofile('/tmp/pwned')", "attribute .tofile"),
    ("x = np.zeros(3).ctypes", "attribute .ctypes"),
    ("x = np.ctypeslib", "np has no 'ctypeslib'"),
    ("x = np.fromfile('/etc/passwd')", "attribute .fromfile"),
    ("x = np.linalg.inv", "np.linalg has no 'inv'"),
    ("g = (i for i in [1])\nx = g.gi_frame", "attribute .gi_frame"),
    ("def f():\n    yield 1\nx = f().gi_frame.f_back.f_globals", "attribute .f_globals"),
    ("x = '{0.real}'.format(1)", "attribute .format"),
    ("x = np._core", "name '_core' starts with '_'"),
    ("_x = 1", "name '_x' starts with '_'"),
    ("global np\nnp = 1", "refused: global"),
    ("class A:\n    pass", "refused: class definition"),
    ("@print\ndef f():\n    pass", "refused: decorator"),
    ("def f(_a):\n    return _a", "name '_a' starts with '_'"),
    ("x = = 1", "not Python"),
    ("Sure! Here is the code you asked for.", "not Python"),
    ("", "empty"),
    ("raise ValueError('nope')", "raised ValueError: nope"),
    ("x = [1][5]", "raised IndexError"),
    ("x = [0] * 10 ** 10", "out of memory"),
    ("x = np.ones((10 ** 5, 10 ** 5))", "out of memory"),
    ("while True:\n    pass", "timed out"),
    ("x = 10 ** 10 ** 8", "timed out"),
    ("x = []\nwhile True:\n    x.append(np.ones(10 ** 6))", "out of memory"),
]


def _run(code: str, time_s: float = 1.0):
    def work(request):
        lv = run_program(code, {"ask": lambda q: request({"q": q})})
        return sorted(lv)
    return run_in_child(work, time_s=time_s, memory_mb=256, on_request=lambda m: {"a": m["q"]})


@pytest.mark.parametrize("code,why", REFUSED, ids=[f"refused{i:02d}" for i in range(len(REFUSED))])
def test_the_sandbox_refuses(code, why, tmp_path):
    # a program refused for its memory gets time to reach the limit on a loaded machine (filling
    # 256 MB took longer than 1 s beside another test run); the time limit is tested by its own cases
    with pytest.raises(SandboxError, match=re.escape(why)):
        _run(code, time_s=1.0 if why == "timed out" else 10.0)
    assert not os.path.exists("/tmp/pwned")


def test_a_harmless_program_runs_and_asks_the_parent():
    assert _run("x = np.zeros((100, 100, 100, 4))\nx[:] = 1\ny = float(x.sum())\nz = ask('hi')") == ["x", "y", "z"]


def test_the_child_process_can_open_no_file_or_socket(tmp_path):
    """The process fence alone (trusted code in the child, no text check): no new file, no socket."""
    target = tmp_path / "written"

    def write(request):
        with open(target, "w") as f:
            f.write("x")

    def connect(request):
        import socket
        socket.create_connection(("127.0.0.1", 9))

    for work, why in ((write, "Too many open files"), (connect, "Too many open files")):
        with pytest.raises(SandboxError, match=why):
            run_in_child(work, time_s=2, memory_mb=64, on_request=lambda m: {})
    assert not target.exists()


def test_check_program_passes_the_official_prompt_examples():
    """Every example program of the official prompts passes the text check (what GPT-4 is shown
    is what the sandbox lets through)."""
    from methods.voxposer.chat_lmp import prompt_text
    for name in LMP_SETTINGS:
        text = prompt_text(name)
        for block in text.split("# Query:")[1:]:
            code = "\n".join(block.split("\n")[1:])
            code = "\n".join(line for line in code.split("\n") if not line.startswith("objects = "))
            if code.strip() and "# done" not in code:
                check_program(code)


def test_quaternion_helpers_match_transforms3d_conventions():
    q = euler2quat(0, 0, np.pi / 2)                     # wxyz, a quarter turn about z
    assert np.allclose(q, [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    assert np.allclose(qmult(q, qinverse(q)), [1, 0, 0, 0])
    assert np.allclose(quat2euler(euler2quat(0.1, -0.2, 0.3)), (0.1, -0.2, 0.3))
    from scipy.spatial.transform import Rotation
    for v in ([0, 0, 1], [0, 0, -1], [1, 0, 0], [0.3, -0.5, 0.2]):
        w = pointat2quat(np.array(v, float))
        z = Rotation.from_quat([w[1], w[2], w[3], w[0]]).apply([0, 0, 1])
        assert np.allclose(z, np.array(v) / np.linalg.norm(v), atol=1e-6)


def test_messages_follow_the_official_chat_layout():
    p = build_prompt("parse_query_obj", "jar", ["jar", "lid"])
    m = build_messages(p)
    assert [x["role"] for x in m] == ["system", "user", "assistant", "user"]
    assert m[0]["content"] == SYSTEM_MESSAGE and m[2]["content"] == ASSISTANT_REPLY
    assert m[3]["content"] == "objects = ['jar', 'lid']\n# Query: jar."
    assert "# Query:" not in m[1]["content"] and "objects = ['jar', 'lid']" not in m[1]["content"].split("```")[1][-40:]
    assert "detect('bottom drawer handle')" in m[1]["content"]
    m = build_messages(build_prompt("get_affordance_map", "a point 2cm above the lid", []))
    assert m[3]["content"] == "# Query: a point 2cm above the lid."


# ------------------------------------------------------------------ a local endpoint
class _Server:
    """An OpenAI-compatible chat-completions server on 127.0.0.1 answering ``answer(messages)``."""

    def __init__(self, answer):
        self.answer, self.requests = answer, []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                outer.requests.append({"path": self.path, "auth": self.headers.get("Authorization"), "body": body})
                status, reply = outer.answer(body["messages"])
                data = reply if isinstance(reply, bytes) else json.dumps(
                    {"choices": [{"message": {"role": "assistant", "content": reply}}]}).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


def _lmp_of(messages) -> str:
    """Which LMP's prompt the request carries (by a line only that prompt's header has)."""
    ctx = messages[1]["content"]
    for name, marker in (("planner", "import action_utils import composer"),
                         ("composer", "from env_utils import execute, reset_to_default_pose"),
                         ("parse_query_obj", "from perception_utils import detect"),
                         ("get_affordance_map", "get_empty_affordance_map"), ("get_avoidance_map", "get_empty_avoidance_map"),
                         ("get_velocity_map", "get_empty_velocity_map"), ("get_rotation_map", "get_empty_rotation_map"),
                         ("get_gripper_map", "get_empty_gripper_map")):
        if marker in ctx:
            return name
    raise AssertionError("unknown prompt")


def _query(messages) -> str:
    return messages[3]["content"].split("# Query: ", 1)[1].rstrip(".")


#: Open Drawer programs in the style of the official prompts' own examples
def _open_drawer_answer(messages, composer_override=None):
    lmp, q = _lmp_of(messages), _query(messages)
    if lmp == "planner":
        s, a = re.match(r"hold the drawer with (\w+) hand and open the bottom drawer with (\w+) hand", q).groups()
        return 200, (f'composer("hold the top drawer with {s} hand")\n'
                     f'composer("grasp the bottom drawer handle with {a} hand while moving at 0.1x speed")\n'
                     f'composer("move {a} hand away from the bottom drawer handle by 15cm, at 0.1x speed")\n# done')
    if lmp == "composer":
        if composer_override is not None:
            return 200, composer_override
        hand = re.search(r"(left|right) hand", q).group(0)
        if q.startswith("hold the top drawer"):
            return 200, (f"movable = parse_query_obj('{hand}')\n"
                         "affordance_map = get_affordance_map('a point 4cm above the center of the top drawer')\n"
                         "gripper_map = get_gripper_map('open everywhere except 1cm above the top drawer')\n"
                         "execute(movable, affordance_map=affordance_map, gripper_map=gripper_map)")
        if q.startswith("grasp the bottom drawer handle"):
            return 200, (f"movable = parse_query_obj('{hand}')\n"
                         "affordance_map = get_affordance_map('a point at the center of bottom drawer handle')\n"
                         "velocity_map = get_velocity_map('0.1x speed')\n"
                         "rotation_map = get_rotation_map('face the bottom drawer handle')\n"
                         "gripper_map = get_gripper_map('open everywhere except 0.1cm around the bottom drawer handle')\n"
                         "execute(movable, affordance_map=affordance_map, velocity_map=velocity_map, "
                         "rotation_map=rotation_map, gripper_map=gripper_map)")
        return 200, (f"movable = parse_query_obj('{hand}')\n"
                     "velocity_map = get_velocity_map('0.1x speed')\n"
                     "affordance_map = get_affordance_map('a point 15cm away from the bottom drawer handle')\n"
                     "execute(movable, velocity_map=velocity_map, affordance_map=affordance_map)")
    if lmp == "parse_query_obj":
        var = re.sub(r"\W", "_", q)
        return 200, f"{var} = detect('{q}')\nret_val = {var}"
    if lmp == "get_affordance_map":
        if "above the center of the top drawer" in q:
            body = ("top_drawer = parse_query_obj('top drawer')\n(min_x, min_y, min_z), (max_x, max_y, max_z) = top_drawer.aabb\n"
                    "x, y, z = top_drawer.position\nz = max_z + cm2index(4, 'z')\n")
        elif "away from" in q:
            body = ("handle = parse_query_obj('bottom drawer handle')\nxyz = handle.position + cm2index(15, handle.normal)\n"
                    "x, y, z = xyz\n")
        else:
            body = "handle = parse_query_obj('bottom drawer handle')\nx, y, z = handle.position\n"
        return 200, "affordance_map = get_empty_affordance_map()\n" + body + "affordance_map[x, y, z] = 1\nret_val = affordance_map"
    if lmp == "get_gripper_map":
        name = "top drawer" if "top drawer" in q else "bottom drawer handle"
        return 200, ("gripper_map = get_empty_gripper_map()\ngripper_map[:, :, :] = 1\n"
                     f"thing = parse_query_obj('{name}')\nset_voxel_by_radius(gripper_map, thing.position, radius_cm=1, value=0)\n"
                     "ret_val = gripper_map")
    if lmp == "get_rotation_map":
        return 200, ("rotation_map = get_empty_rotation_map()\nhandle = parse_query_obj('bottom drawer handle')\n"
                     "rotation_map[:, :, :] = pointat2quat(-handle.normal)\nret_val = rotation_map")
    if lmp == "get_velocity_map":
        return 200, "velocity_map = get_empty_velocity_map()\nvelocity_map[:] = 0.1\nret_val = velocity_map"
    return 200, "ret_val = None"


@pytest.fixture
def server():
    made = []

    def start(answer):
        s = _Server(answer)
        made.append(s)
        return s
    yield start
    for s in made:
        s.close()


def test_the_client_caches_by_request_and_sends_the_key_from_the_environment(server, tmp_path, monkeypatch):
    s = server(lambda m: (200, "```python\nx = 1\n```"))
    monkeypatch.setenv("TEST_LMP_KEY", "sk-test")
    ep = ChatEndpoint(s.url, "served-model", api_key_env="TEST_LMP_KEY", cache=ResponseCache(tmp_path / "c"))
    assert ep.complete("abc\n# Query: q.", stop=["# Query: "]) == "x = 1"      # fences and 'python' stripped
    assert ep.complete("abc\n# Query: q.", stop=["# Query: "]) == "x = 1"
    assert len(s.requests) == 1 and ep.cache_hits == 1
    r = s.requests[0]
    assert r["path"] == "/v1/chat/completions" and r["auth"] == "Bearer sk-test"
    assert r["body"]["model"] == "served-model" and r["body"]["temperature"] == 0.0 and r["body"]["max_tokens"] == 512
    assert "sk-test" not in json.dumps([json.loads(p.read_text()) for p in (tmp_path / "c").iterdir()])


@pytest.mark.parametrize("status,reply,why", [(500, "oops", "HTTP 500"), (200, b"not json", "not a chat completion"),
                                              (200, b'{"choices": []}', "not a chat completion")])
def test_a_broken_endpoint_is_a_chat_error(server, status, reply, why):
    s = server(lambda m: (status, reply))
    with pytest.raises(ChatError, match=why):
        ChatEndpoint(s.url, "m", retries=0).complete("x\n# Query: q.", stop=[])


def test_config_errors_name_the_field(monkeypatch):
    from methods.config import ConfigError
    from methods.voxposer import VoxPoserRunner
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    monkeypatch.delenv("VOXPOSER_LMP_MODEL", raising=False)
    with pytest.raises(ConfigError, match="lmp_base_url"):
        VoxPoserRunner({"lmp": "openai", "lmp_model": "m"})
    with pytest.raises(ConfigError, match="lmp_model"):
        VoxPoserRunner({"lmp": "openai", "lmp_base_url": "http://127.0.0.1:1/v1"})
    with pytest.raises(ConfigError, match="lmp_base_url"):
        VoxPoserRunner({"lmp": "openai", "lmp_model": "m", "lmp_base_url": "file:///etc"})


def _episode(url, cache, task="open_drawer"):
    from methods.voxposer import VoxPoserRunner
    from tasks.env import BimanualEnv
    runner = VoxPoserRunner({"lmp": "openai", "lmp_base_url": url, "lmp_model": "fixed-programs",
                             "lmp_cache": str(cache)}, profile="smoke")
    env = BimanualEnv(task, image_size=runner.config.image_size)
    try:
        r = runner.run_episode(env, 8_800_000, acting_arm="right")
    finally:
        env.close()
    return runner, r


@pytest.mark.integration
def test_an_episode_through_the_endpoint_then_from_the_cache(server, tmp_path):
    s = server(_open_drawer_answer)
    runner, r = _episode(s.url, tmp_path / "cache")
    assert r.failure != "lmp_error", runner.trace
    subgoals = [t for t in runner.trace if t["event"] == "subgoal"]
    assert len(subgoals) == 3 and r.keyframes > 0
    asked = {(_lmp_of(q["body"]["messages"])) for q in s.requests}
    assert asked == {"planner", "composer", "parse_query_obj", "get_affordance_map", "get_gripper_map",
                     "get_rotation_map", "get_velocity_map"}
    tags = runner.tags()
    assert tags["lmp"] == "openai" and tags["lmp_model"] == "fixed-programs" and "lmp" not in tags["stand_ins"]
    assert tags["lmp_endpoint"].startswith("127.0.0.1:") and tags["lmp_source"].startswith("openai:fixed-programs:")
    n = len(s.requests)
    runner2, r2 = _episode(s.url, tmp_path / "cache")
    assert len(s.requests) == n                                   # a rerun asks the server nothing
    assert (r2.failure, r2.keyframes, r2.steps) == (r.failure, r.keyframes, r.steps)


@pytest.mark.integration
@pytest.mark.parametrize("program,why", [
    ("import os\nos.system('touch /tmp/pwned')", "contains 'import'"),
    ("movable = parse_query_obj('right hand')\nwhile True:\n    pass", "timed out"),
    ("x = open('/etc/passwd').read()", "name 'open' is not defined"),
    ("Here is the plan: first move the hand.", "not Python"),
    ("movable = parse_query_obj('bottom drawer handle')\naffordance_map = get_affordance_map('a point 5cm into "
     "the bottom drawer handle')\nexecute(movable, affordance_map)", "object-centric"),
])
def test_a_bad_composer_program_ends_the_episode_as_lmp_error(server, tmp_path, program, why):
    s = server(lambda m: _open_drawer_answer(m, composer_override=program))
    runner, r = _episode(s.url, tmp_path / "cache")
    assert r.failure == "lmp_error" and not r.success
    errors = [t for t in runner.trace if t["event"] == "lmp_error"]
    assert len(errors) == 1 and why in errors[0]["message"]
    assert not os.path.exists("/tmp/pwned")


@pytest.mark.integration
def test_an_endpoint_that_fails_ends_the_episode_as_lmp_error(server, tmp_path):
    s = server(lambda m: (503, "busy"))
    runner, r = _episode(s.url, tmp_path / "cache")
    assert r.failure == "lmp_error" and r.keyframes == 0
    assert "HTTP 503" in [t for t in runner.trace if t["event"] == "lmp_error"][0]["message"]
