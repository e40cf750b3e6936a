"""``--backend ray``: episodes on Ray actors, each holding one environment and one planner.

What a worker machine needs: this package and its dependencies installed (`pip install hybridgrasp[ray]`,
the same version as the driver's) and the Ray version of the cluster. Nothing else: the object set, the
robot folder and a learned planner's weights travel through Ray's object store as the driver read them, and
new weights each training iteration the same way. An actor that dies mid-episode is replaced and the episode
run again; records come back in index order, so the driver writes every episode exactly once.
"""

from __future__ import annotations

import dataclasses
import io
import os
import shutil
import tarfile
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path

from hybridgrasp.collect.rollout import Roller, RolloutSpec
from hybridgrasp.errors import UserError
from hybridgrasp.logs.records import Episode
from hybridgrasp.policies.base import PlannerSettings, Weights
from hybridgrasp.sim.config import logged_sim

IN_FLIGHT = 4
"""Episodes queued on each actor, so that it never waits for the driver between two."""
CHECKPOINT_FILES = ("config.json", "model.safetensors")


MIN_RAY = (2, 52)
"""The first Ray release with token authentication: before it anyone who reaches a Ray node's ports can run code
in it (its services move pickled objects)."""


def import_ray():
    try:
        import ray
    except ImportError:
        raise UserError("--backend ray needs Ray: pip install -e '.[ray]'") from None
    version = tuple(int(p) for p in ray.__version__.split(".")[:2] if p.isdigit())
    if version < MIN_RAY:
        raise UserError(f"--backend ray needs Ray {'.'.join(map(str, MIN_RAY))} or newer (token authentication); "
                        f"this is {ray.__version__}: pip install -U 'ray>=2.52'")
    return ray


def _speaks_grpc(address: str) -> bool:
    """Whether an HTTP/2 (gRPC) server answers at ``HOST:PORT``: it sends a SETTINGS frame once it reads the
    client's preface. Something else listening there (a web server, a database) does not, and Ray would retry
    it for minutes."""
    import socket

    host, _, port = address.removeprefix("ray://").rpartition(":")
    with socket.create_connection((host or "127.0.0.1", int(port)), timeout=5) as s:
        s.settimeout(5)
        s.sendall(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0]))
        try:
            header = s.recv(9)
        except OSError:
            return False
    return len(header) >= 4 and header[3] == 4  # frame type 4: SETTINGS


def _reachable(address: str) -> None:
    """A one-line error, at once, unless something listens at ``HOST:PORT`` (Ray itself retries for minutes)."""
    import socket

    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=5).close()
    except (OSError, ValueError) as exc:
        reason = "not HOST:PORT" if isinstance(exc, ValueError) else (exc.strerror or type(exc).__name__)
        raise UserError(f"cannot reach a Ray cluster at {address!r}: {reason}") from None


def connect(address: str | None):
    """Join the cluster at ``address`` (``auto``: the one running here; None: ``$RAY_ADDRESS`` where set) or
    start a Ray of this command's own on this machine, even beside another one here (which Ray would join)."""
    ray = import_ray()
    if ray.is_initialized():
        return ray
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address not in (None, "auto"):
        _reachable(address)
        if not address.startswith("ray://") and not _speaks_grpc(address):
            raise UserError(f"cannot reach a Ray cluster at {address!r}: something listens there, but not Ray's "
                            "GCS (no gRPC server answered)")
    # Token authentication for the Ray this command starts, whatever the release's default (docs/scaling.md).
    os.environ.setdefault("RAY_AUTH_MODE", "token")
    try:
        ray.init(address=address or "local", include_dashboard=False, log_to_driver=False, configure_logging=False,
                 **({} if address else {"num_cpus": os.cpu_count(), "_node_ip_address": "127.0.0.1"}))
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise UserError(f"cannot reach a Ray cluster at {address!r}: {str(exc).splitlines()[0]}") from None
    return ray


def _tar(folder: Path, names: tuple[str, ...] | None = None) -> bytes:
    """A folder (or the named files in it) as tar bytes: what a worker machine rebuilds it from."""
    data = io.BytesIO()
    with tarfile.open(fileobj=data, mode="w") as tar:
        for path in sorted(folder.rglob("*")) if names is None else [folder / n for n in names]:
            if path.is_file():
                tar.add(path, arcname=str(path.relative_to(folder)), recursive=False)
    return data.getvalue()


def pack(spec: RolloutSpec) -> dict:
    """The spec with the files it names (object set, robot folder, checkpoint) as bytes, and the strings a
    record must carry as the driver would write them."""
    from hybridgrasp.sim.objects import NAMED_SETS, load_object_set

    files = {}
    if spec.objects not in NAMED_SETS:
        files["objects"] = _tar(Path(spec.objects))
    if spec.config.robot != "floating" and spec.config.robot_dir is not None:
        files["robot"] = _tar(Path(spec.config.robot_dir))
    if spec.checkpoint is not None:
        files["checkpoint"] = _tar(Path(spec.checkpoint), CHECKPOINT_FILES)
    return {"spec": spec, "files": files, "object_set": load_object_set(spec.objects).source,
            "checkpoint": str(spec.checkpoint) if spec.checkpoint is not None else None,
            "env": logged_sim(spec.config)}


def unpack(payload: dict, root: Path) -> RolloutSpec:
    """The spec, its files rebuilt under ``root`` (on whatever machine the actor runs)."""
    spec, changes = payload["spec"], {}
    for name, data in payload["files"].items():
        with tarfile.open(fileobj=io.BytesIO(data)) as tar:
            tar.extractall(root / name, filter="data")
    if "objects" in payload["files"]:
        changes["objects"] = str(root / "objects")
    if "checkpoint" in payload["files"]:
        changes["checkpoint"] = root / "checkpoint"
    if "robot" in payload["files"]:
        changes["config"] = dataclasses.replace(spec.config, robot_dir=root / "robot")
    return dataclasses.replace(spec, **changes)


ACTOR_PREFIX = "hybridgrasp-actor-"
"""An actor's temporary folder is ``<tmp>/hybridgrasp-actor-<pid>-<random>``: the pid says whose it is."""


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this machine (a zombie, killed but not yet reaped, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state not in ("Z", "X")


def sweep_dead_actors(tmp: Path) -> list[Path]:
    """Remove the temporary folders of actors that died on this machine without closing (``ray.kill``, a
    crash, SIGKILL): each new actor sweeps them, so a replaced actor's files go when its successor starts."""
    removed = []
    for folder in tmp.glob(f"{ACTOR_PREFIX}*-*"):
        pid = folder.name[len(ACTOR_PREFIX):].split("-", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


class _Actor:
    """One environment and one planner in a Ray worker process (wrapped by ``ray.remote`` when used)."""

    def __init__(self, payload: dict) -> None:
        sweep_dead_actors(Path(tempfile.gettempdir()))
        self.root = Path(tempfile.mkdtemp(prefix=f"{ACTOR_PREFIX}{os.getpid()}-"))
        self.payload = {k: payload[k] for k in ("object_set", "checkpoint", "env")}
        self.roller = Roller(unpack(payload, self.root))

    def where(self) -> tuple[int, str]:
        import ray

        return os.getpid(), ray.get_runtime_context().get_node_id()

    def run(self, episode: int, settings: PlannerSettings | None, seed: int | None) -> Episode:
        import ray

        if settings is not None and settings.weights is not None and settings.weights.handle is not None:
            state = ray.get(settings.weights.handle[0])
            settings = dataclasses.replace(settings, weights=Weights(settings.weights.version, state=state))
        record = self.roller.run(episode, settings, seed)
        # the record as the driver would make it, not with the paths this machine rebuilt its files under
        return dataclasses.replace(record, object_set=self.payload["object_set"],
                                   checkpoint=self.payload["checkpoint"], env=self.payload["env"])

    def close(self) -> None:
        """Remove the files this actor rebuilt (``ray.kill`` ends the process without running finalisers)."""
        shutil.rmtree(self.root, ignore_errors=True)


class RayRunner:
    """``EpisodeRunner``'s interface on ``workers`` Ray actors (one CPU each, wherever the cluster has one)."""

    def __init__(self, spec: RolloutSpec, workers: int, address: str | None) -> None:
        self.ray = connect(address)
        self.workers = workers
        self._payload = self.ray.put(pack(spec))
        self._remote = self.ray.remote(num_cpus=1, max_restarts=0)(_Actor)
        self.actors = [self._start() for _ in range(workers)]
        self.replaced = 0
        self.nodes = len({node for _, node in self.where()})
        """How many cluster nodes the actors started on."""

    def _start(self):
        actor = self._remote.remote(self._payload)
        try:
            self.ray.get(actor.where.remote())  # built and reported up front: a bad object set fails here
        except self.ray.exceptions.RayActorError as exc:
            raise UserError(f"a Ray actor could not start: {str(exc.__cause__ or exc).splitlines()[-1]}") from None
        return actor

    def where(self) -> list[tuple[int, str]]:
        """(process id, Ray node id) of each actor."""
        return self.ray.get([a.where.remote() for a in self.actors])

    def publish(self, state: Mapping, version: int) -> Weights:
        """New weights, put once into the object store for every actor."""
        tensors = {k: v.detach().cpu() for k, v in state.items()}
        return Weights(version, handle=(self.ray.put(tensors),))  # a tuple: Ray then passes the ref itself

    def run(self, episodes: list[int], settings: PlannerSettings | None = None,
            seed: int | None = None) -> Iterator[Episode]:
        """Records of the given episode indices, in index order; a dead actor's episodes run again."""
        ray, todo, done, pending, yielded = self.ray, list(episodes), {}, {}, 0
        queued = {id(a): 0 for a in self.actors}
        while yielded < len(episodes):
            for actor in self.actors:
                while todo and queued[id(actor)] < IN_FLIGHT:
                    episode = todo.pop(0)
                    pending[actor.run.remote(episode, settings, seed)] = (episode, actor)
                    queued[id(actor)] += 1
            ready, _ = ray.wait(list(pending), num_returns=1)
            episode, actor = pending.pop(ready[0])
            queued[id(actor)] = queued.get(id(actor), 1) - 1
            try:
                done[episode] = ray.get(ready[0])
            except ray.exceptions.RayActorError:
                self._replace(actor, pending, todo, queued)
                todo.insert(0, episode)
                todo.sort()
            while yielded < len(episodes) and episodes[yielded] in done:
                yield done.pop(episodes[yielded])
                yielded += 1

    def _replace(self, dead, pending: dict, todo: list, queued: dict) -> None:
        """A new actor for a dead one; its other queued episodes go back to the queue."""
        if dead not in self.actors:
            return
        for ref, (episode, actor) in list(pending.items()):
            if actor is dead:
                del pending[ref]
                todo.append(episode)
        fresh = self._start()
        self.actors[self.actors.index(dead)] = fresh
        queued.pop(id(dead), None)
        queued[id(fresh)] = 0
        self.replaced += 1

    def close(self) -> None:
        try:  # each actor removes its files; a dead one's are past reach
            self.ray.get([a.close.remote() for a in self.actors], timeout=30)
        except (self.ray.exceptions.RayError, TimeoutError):
            pass
        for actor in self.actors:
            self.ray.kill(actor)
        self.actors = []

    def __enter__(self) -> RayRunner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
