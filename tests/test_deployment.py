"""A run's deployment (who plays an agent, which body is a robot) is read from the scenario file's own
keys by the services, apart from the model: pcm_lib's scenario refuses those keys."""

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from pcm_lib.scenario import ScenarioError, builtin_path, load_scenario
from services.runtime.deployment import Deployment, load_deployed
from services.runtime.node import RunSpec, physical_robots, resolve

ROOT = Path(__file__).resolve().parents[1]
SITUATION1 = builtin_path("situation1").read_text()
ROBOT_ENTITY = ('{ name = "agent1", kind = "agent", body = "cozmo" }',
                '{ name = "agent1", kind = "agent", body = "cozmo", robot = "cozmo1" }')
HUMAN_AGENT = ('name = "agent2"\nprefs', 'name = "agent2"\nkind = "human"\nprefs')


def scenario_file(tmp_path: Path, *replacements: tuple[str, str], name: str = "deployed.toml") -> Path:
    text = SITUATION1
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new, 1)
    path = tmp_path / name
    path.write_text(text)
    return path


def test_the_deployment_is_read_from_the_scenario_files_keys_and_the_model_is_the_same(tmp_path):
    sc, deployment = load_deployed(scenario_file(tmp_path, ROBOT_ENTITY, HUMAN_AGENT))
    assert deployment == Deployment(humans=("agent2",), robots={"agent1": "cozmo1"})
    assert sc == load_scenario("situation1")  # the model of the file without those keys
    assert load_deployed("situation1")[1] == Deployment()


def test_pcm_lib_alone_refuses_the_deployment_keys(tmp_path):
    with pytest.raises(ScenarioError, match=r"entities\.0\.robot: Extra inputs are not permitted"):
        load_scenario(scenario_file(tmp_path, ROBOT_ENTITY))
    with pytest.raises(ScenarioError, match=r"agents\.1\.kind: Extra inputs are not permitted"):
        load_scenario(scenario_file(tmp_path, HUMAN_AGENT))


@pytest.mark.parametrize("replacement, message", [
    (('{ name = "cube1", kind = "object", body = "cube" }',
      '{ name = "cube1", kind = "object", body = "cube", robot = "cozmo1" }'),
     "entities.2.robot: only agents can be physical robots"),
    (('{ name = "agent1", kind = "agent", body = "cozmo" }', '{ name = "agent1", kind = "agent", body = "cozmo", robot = 3 }'),
     "entities.0.robot: Input should be a valid string"),
    (('name = "agent2"\nprefs', 'name = "agent2"\nkind = "robot"\nprefs'),
     "agents.1.kind: Input should be 'pcm' or 'human'"),
    (("[conditions.dp2.agents.agent1]\ndp = 2", '[conditions.dp2.agents.agent1]\ndp = 2\nkind = "person"'),
     "conditions.dp2.agents.agent1.kind: Input should be 'pcm' or 'human'"),
    # a malformed table around a deployment key: the model's own validation names what is wrong
    (('name = "agent2"\nprefs', 'kind = "human"\nprefs'), "agents.1.name: Field required"),
    (('{ name = "agent1", kind = "agent", body = "cozmo" }', '{ name = "agent1", body = "cozmo", robot = "c" }'),
     "entities.0.kind: Field required"),
    (('{ name = "agent1", kind = "agent", body = "cozmo" }', '{ kind = "agent", body = "cozmo", robot = "c" }'),
     "entities.0.name: Field required"),
])
def test_a_bad_deployment_key_names_its_field(tmp_path, replacement, message):
    path = scenario_file(tmp_path, replacement)
    with pytest.raises(ScenarioError) as err:
        load_deployed(path)
    assert str(err.value) == f"{path}: invalid scenario: {message}"


def test_a_condition_may_say_a_person_plays_an_agent(tmp_path):
    path = scenario_file(tmp_path, ("[conditions.dp3.agents.agent1]\ndp = 3",
                                    '[conditions.dp3.agents.agent1]\ndp = 3\nkind = "human"'))
    assert load_deployed(path, "dp3")[1].humans == ("agent1",)
    assert load_deployed(path, "dp1")[1].humans == ()
    assert load_deployed(path)[1].humans == ()  # the first condition's


def test_the_runs_spec_adds_people_and_checks_its_robots_against_the_file(tmp_path):
    path = scenario_file(tmp_path, ROBOT_ENTITY, HUMAN_AGENT)
    spec = RunSpec(str(path), "dp1", 0, "r", tmp_path / "out", humans=("agent1",))
    setup, _, deployment = resolve(spec)
    assert deployment.humans == ("agent1", "agent2") and deployment.robots == {"agent1": "cozmo1"}
    with pytest.raises(ScenarioError, match=r"--human 'agent9': not an agent of situation1"):
        resolve(RunSpec(str(path), "dp1", 0, "r", tmp_path / "out", humans=("agent9",)))
    with pytest.raises(ScenarioError, match=r"agent1 is physical \(robot = \.\.\.\): give --robots FILE"):
        physical_robots(spec, setup, deployment)
    robots = tmp_path / "robots.toml"
    robots.write_text('[robots.cozmo1]\nbody = "agent2"\nfake = true\n')
    with pytest.raises(ScenarioError, match=r"robots\.cozmo1\.body is 'agent2', the scenario says 'agent1'"):
        physical_robots(RunSpec(str(path), "dp1", 0, "r", tmp_path / "out", robots=str(robots)), setup, deployment)
    robots.write_text('[robots.cozmo1]\nbody = "agent1"\nfake = true\n')
    found = physical_robots(RunSpec(str(path), "dp1", 0, "r", tmp_path / "out", robots=str(robots)), setup, deployment)
    assert list(found) == ["agent1"] and found["agent1"].name == "cozmo1"


def test_pcm_run_reads_a_robot_named_by_the_scenario_file(tmp_path):
    """Refused before anything starts: the file names a robot and the run has no robots file."""
    path = scenario_file(tmp_path, ROBOT_ENTITY)
    r = subprocess.run([sys.executable, "-m", "services.cli", "run", str(path), "--out", str(tmp_path / "run")],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip() == "error: situation1: agent1 is physical (robot = ...): give --robots FILE"
    assert not (tmp_path / "run" / "summary.json").exists()


def count_calls(monkeypatch, calls: Counter, name: str, *modules) -> None:
    """Count the calls of the function ``name`` as each of ``modules`` calls it (the real one runs)."""
    for module in modules:
        real = getattr(module, name)

        def counted(*args, _real=real, **kwargs):
            calls[name] += 1
            return _real(*args, **kwargs)

        monkeypatch.setattr(module, name, counted)


def test_pcm_run_reads_its_files_and_checks_its_transport_once(tmp_path, monkeypatch, capsys):
    """Start-up reads the scenario file once, the robots file once and checks the transport once; what
    follows (the launcher, the in-process run) takes what was read."""
    import services.cli.run as cli_run
    import services.cozmo_gateway.robots_file as robots_file
    import services.runtime.deployment as deployment
    import services.runtime.inproc as inproc
    from services.cli import main

    calls = Counter()
    count_calls(monkeypatch, calls, "read_scenario", deployment)
    count_calls(monkeypatch, calls, "load_robots", robots_file)
    count_calls(monkeypatch, calls, "check_transport", cli_run, inproc)
    robots = tmp_path / "robots.toml"
    robots.write_text('[robots.cozmo1]\nbody = "agent1"\nfake = true\n')
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("")
    # a launched run with a robot, refused at its last check (--out), after the launcher was built
    assert main(["run", str(scenario_file(tmp_path, ROBOT_ENTITY)), "--robots", str(robots),
                 "--out", str(not_a_dir)]) == 2
    assert capsys.readouterr().err.strip() == f"error: --out {not_a_dir}: exists and is not a directory"
    assert calls == {"read_scenario": 1, "load_robots": 1, "check_transport": 1}
    calls.clear()
    assert main(["run", "situation1", "--transport", "inproc", "--out", str(tmp_path / "run")]) == 0
    assert calls == {"read_scenario": 1, "check_transport": 1}


def test_an_experiment_refuses_a_file_that_deploys_people_or_robots_naming_them(tmp_path):
    path = scenario_file(tmp_path, ROBOT_ENTITY, HUMAN_AGENT)
    out = subprocess.run([sys.executable, "-m", "services.cli", "experiment", str(path), "--trials", "1",
                          "--out", str(tmp_path / "exp")], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 2, out.stderr
    line = out.stderr.strip()
    assert "\n" not in line and "agent2 played by a person" in line and "agent1 embodied by robot 'cozmo1'" in line
    assert not (tmp_path / "exp").exists()
    from services.runtime.deployment import load_simulated
    assert load_simulated("situation1") == load_scenario("situation1")


def pcm_run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", "run", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout)


@pytest.mark.parametrize("transport", ["direct", "inproc"])
def test_robots_need_the_zenoh_transport_off_it(tmp_path, transport):
    """Off zenoh no gateway runs: a robot is refused in one line before anything starts."""
    robot = scenario_file(tmp_path, ROBOT_ENTITY, name="robot.toml")
    r = pcm_run(str(robot), "--transport", transport, "--out", str(tmp_path / "r"), timeout=60)
    assert r.returncode == 2 and r.stderr.strip() == (
        f"error: agent1 (robot = 'cozmo1'): robots need their gateway processes: run physical bodies with "
        f"--transport zenoh, not {transport}")
    assert not (tmp_path / "r").exists()


def test_a_person_off_zenoh_is_played_by_its_mind_as_in_the_file_without_the_key(tmp_path):
    """A person the file names, off zenoh, is played by its PCM mind, and the run says so: the pure
    loop and the in-process services give, bit for bit, the trajectory of the same seed of the file
    without ``kind = "human"``."""
    person = scenario_file(tmp_path, HUMAN_AGENT, name="person.toml")
    keyless = scenario_file(tmp_path, name="keyless.toml")
    notice = '# agent2 (kind = "human") is played by its PCM mind: a person plays only over --transport zenoh'
    trajectories = {}
    for name, path, transport in (("person direct", person, "direct"), ("person inproc", person, "inproc"),
                                  ("keyless direct", keyless, "direct")):
        out = tmp_path / name.replace(" ", "-")
        r = pcm_run(str(path), "--seed", "3", "--transport", transport, "--out", str(out))
        assert r.returncode == 0, r.stderr
        assert (notice in r.stderr.splitlines()) == (path == person)
        trajectories[name] = json.loads((out / "trajectory.json").read_text())
    assert len(trajectories["keyless direct"]) == 70
    assert trajectories["person direct"] == trajectories["keyless direct"]
    assert trajectories["person inproc"] == trajectories["keyless direct"]
    # the person's agent acts, as its mind decides (a person who never came would have stayed)
    assert {row["agent2"]["move"] for row in trajectories["person inproc"]} != {"stay"}
