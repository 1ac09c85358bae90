"""The run store: the one owner of every artifact in a run directory (paths, typed load/save, stamps).

Layout of `RUN/` (every path is derived here and nowhere else):
    config.yaml                   the resolved config of the latest command that changed settings
    run.json                      what the run was made from (scene path and format)
    .lock                         flock'd by the commands that write into the run (`RunStore.lock`)
    preprocess/                   masks, trees, crop features (format: `openhype.core.mask_data`), stamp.json
    preprocess.staged/            the images an unfinished preprocess has done, under its cache key (it resumes)
    autoencoder/                  autoencoder.pt, latents.npz (`openhype.core.latents`), stamp.json
    field/NAME/                   field.pt, checkpoint.pt, train.json, stamp.json of one trained field;
                                  NAME is the kind ("splat") or KIND-VARIANT for an ablation ("splat-latent")
    eval/NAME/results.json        metrics of field NAME, or of the 2D baseline (NAME "2d-baseline")
    eval/NAME/results-SUITE.json  metrics on other labels (SUITE names the label format and protocol)
    compare/UNIT.json             records of `openhype compare`'s finished units (in its per-seed runs)
    cache/NAME-FEATURES/          decoded.npy, canonical.npy, index.npy, stamp.json: the decoded geodesics
                                  of field NAME's Gaussians (FEATURES: lifted | learned) for the query path
                                  `query.path=gaussians` (`openhype.query.gaussians`); rebuilt when stale
    pictures/                     relevancy strips, Poincare-disk plots, query pictures

Validity (one mechanism for every stage): each artifact folder holds `stamp.json`, a `Stamp` with `key`
(a hash of the settings it was made with and of the digests of its inputs), `digest` (the identity of
this very output) and `inputs` (upstream artifact -> its digest when this one was made). A stage whose
stamp key matches what it would compute now reuses its output; a downstream artifact whose recorded input
digest differs from the input's current digest is stale, and loading it is refused with a message that
says what to rerun. Every write goes through `openhype.core.atomic`; a stamp is written last, so an artifact
without a stamp is unfinished and never reused. torch and the loaders are imported where a load or save
needs them: opening a run and checking its config stay instant.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import hashlib
import io
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from openhype.core import atomic
from openhype.core.config import Config
from openhype.core.config_loader import dump_config, read_yaml_file, section_from_dict
from openhype.core.data.frame import SPLITS
from openhype.core.errors import InputError
from openhype.core.mask_data import MaskData, load_mask_data, read_manifest
from representations.registry import build_field, field_config_class

if TYPE_CHECKING:
    import numpy as np
    import torch

    from hyperbolic.autoencoder import HyperbolicAutoencoder
    from openhype.core.data import Scene
    from openhype.core.latents import MaskLatents
    from representations.base import SceneField

STAMP = "stamp.json"
CACHED_PARTS = ("decoded", "canonical", "index")  # the arrays of a decoded-Gaussians cache
BASELINE_2D = "2d-baseline"


# ------------------------------------------------------------------------------------------ stamps
def digest_of(*parts: bytes | str) -> str:
    """sha256 hex digest of byte strings (str parts are UTF-8 encoded)."""
    digest = hashlib.sha256()
    for part in parts:
        digest.update(part.encode() if isinstance(part, str) else part)
        digest.update(b"\0")
    return digest.hexdigest()


def stamp_key(settings: Any, inputs: dict[str, str]) -> str:
    """The key of an artifact made with `settings` (JSON-able) from `inputs` (name -> digest)."""
    return digest_of(json.dumps({"settings": settings, "inputs": inputs}, sort_keys=True, default=str))


@dataclasses.dataclass(frozen=True)
class Stamp:
    """What an artifact was made from (see the module docstring)."""

    stage: str
    key: str
    digest: str
    inputs: dict[str, str]
    info: dict[str, Any] = dataclasses.field(default_factory=dict)  # e.g. the steps of a field

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _read_stamp(folder: Path) -> Stamp | None:
    try:
        data = json.loads((folder / STAMP).read_text())
        return Stamp(str(data["stage"]), str(data["key"]), str(data["digest"]), dict(data["inputs"]),
                     dict(data.get("info", {})))
    except FileNotFoundError:
        return None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError):
        raise InputError(f"{folder / STAMP}: unreadable stamp; delete {folder} and rerun its stage") from None


def _torch_bytes(value: Any) -> bytes:
    import torch

    buffer = io.BytesIO()
    torch.save(value, buffer)
    return buffer.getvalue()


def _load_torch(path: Path, what: str, rerun: str) -> Any:
    """torch.load of a run file; a truncated or foreign file is bad input naming the file."""
    import torch

    try:
        # memory-mapped: the tensors are read from the file as they are copied into the field, not held twice
        return torch.load(path, map_location="cpu", weights_only=False, mmap=True)
    except FileNotFoundError:
        raise InputError(f"{path}: missing; run `{rerun}` first") from None
    except Exception as error:  # torch raises RuntimeError, pickle and zip errors for damaged files
        raise InputError(f"{path}: not a readable {what} ({type(error).__name__}); delete it and run "
                         f"`{rerun}` again") from None


# ------------------------------------------------------------------------------------------- store
class RunStore:
    """A run directory: its layout, typed loads and saves, and the validity of what it holds.

    Loaded inputs (scene, mask data, auto-encoder, latents) are cached on the store; a save through
    the store drops the caches it makes stale.
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self._cache: dict[Any, Any] = {}

    # -- layout ----------------------------------------------------------------------------------
    @property
    def config_file(self) -> Path:
        return self.root / "config.yaml"

    @property
    def run_info_file(self) -> Path:
        return self.root / "run.json"

    @property
    def lock_file(self) -> Path:
        return self.root / ".lock"

    @property
    def preprocess_dir(self) -> Path:
        return self.root / "preprocess"

    @property
    def preprocess_staged_dir(self) -> Path:
        return self.root / "preprocess.staged"

    @property
    def autoencoder_dir(self) -> Path:
        return self.root / "autoencoder"

    @property
    def autoencoder_file(self) -> Path:
        return self.autoencoder_dir / "autoencoder.pt"

    @property
    def latents_file(self) -> Path:
        return self.autoencoder_dir / "latents.npz"

    @staticmethod
    def field_name(kind: str, variant: str | None = None) -> str:
        """NAME of a field folder: the kind, or KIND-VARIANT for an ablation trained beside it."""
        return kind if variant is None else f"{kind}-{variant}"

    def field_dir(self, name: str) -> Path:
        return self.root / "field" / name

    def field_file(self, name: str) -> Path:
        return self.field_dir(name) / "field.pt"

    def checkpoint_file(self, name: str) -> Path:
        return self.field_dir(name) / "checkpoint.pt"

    def train_info_file(self, name: str) -> Path:
        return self.field_dir(name) / "train.json"

    def results_file(self, name: str, suite: str | None = None) -> Path:
        """RUN/eval/NAME/results.json (native labels) or results-SUITE.json."""
        return self.root / "eval" / name / ("results.json" if suite is None else f"results-{suite}.json")

    def compare_record_file(self, unit: str) -> Path:
        return self.root / "compare" / f"{unit}.json"

    @property
    def pictures_dir(self) -> Path:
        return self.root / "pictures"

    @property
    def segments_dir(self) -> Path:
        """`openhype segment`'s output (tree.json, segments.ply, segments.png), which the viewer reads."""
        return self.root / "segments"

    def gaussian_cache_dir(self, name: str, features: str) -> Path:
        return self.root / "cache" / f"{name}-{features}"

    # -- the run folder itself -------------------------------------------------------------------
    def require(self) -> RunStore:
        """This store, or `InputError` when RUN is not an existing run directory."""
        if self.root.exists() and not self.root.is_dir():
            raise InputError(f"{self.root}: is a file, not a run directory")
        if not self.root.is_dir():
            raise InputError(f"{self.root}: no such run directory")
        return self

    def check_writable_location(self, scene_root: Path | None = None) -> None:
        """RUN may be created here: not a file, and neither the scene folder nor inside it (a later
        `synth` there would delete the run; the scene hash would include the run)."""
        if self.root.exists() and not self.root.is_dir():
            raise InputError(f"{self.root}: is a file, not a run directory")
        if scene_root is not None:
            run, scene = self.root.resolve(), Path(scene_root).resolve()
            if run == scene or scene in run.parents:
                raise InputError(f"{self.root}: the run directory may not be the scene folder or inside it "
                                 f"({scene})")

    @contextlib.contextmanager
    def lock(self, command: str, shared: bool = False) -> Iterator[None]:
        """Hold RUN/.lock while `command` writes into the run. Exclusive (the default: preprocess, train-ae,
        train, demo, compare and sweep, which replace artifacts): no other command may hold it, and holding
        it, the temporaries of an earlier killed writer are cleared away. Shared (eval, query, render,
        segment, export and the viewer's start, which only add their own artifacts): any number at once,
        none beside an exclusive holder, so train's clean-up never meets their temporaries. The lock is an
        advisory `flock`, released when the process ends (also by a crash or a kill). The file stays (an
        unlinked lock file could be held by one command while a third locks a new one), except that a command
        that wrote nothing into an otherwise empty run removes the lock file it made (and the run folder, if it
        made that too). A run that cannot be written at all (a read-only mount) is read under no lock: no writer
        can change it."""
        if not shared:
            atomic.check_writable(self.root)  # a read-only run answers now, not after the work
        created = not self.root.exists()
        made_lock = not self.lock_file.exists()
        handle = self._open_lock_file(create=not shared or not created)
        if handle is None:  # shared, and the run cannot hold a lock file: nothing can write there either
            yield
            return
        try:
            try:
                fcntl.flock(handle, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
            except OSError as error:
                if error.errno not in (errno.EAGAIN, errno.EACCES):
                    raise
                holder = os.pread(handle, 200, 0).decode(errors="replace").strip() or "another command"
                raise InputError(f"{self.root}: in use by {holder}; wait for it to finish") from None
            try:
                name = f"`openhype {command}` (pid {os.getpid()})".encode()
                os.ftruncate(handle, 0)  # the latest holder is the one named to a refused command
                os.pwrite(handle, name, 0)
            except OSError:  # a lock file opened read-only (a read-only run): nothing to name
                pass
            if not shared:
                atomic.remove_partials(self.root)  # what a killed writer left; no writer can be working now
            try:
                yield
            finally:
                if made_lock and [path.name for path in self.root.iterdir()] == [self.lock_file.name]:
                    # a command that failed before writing leaves nothing behind, not even the lock file it
                    # made (nothing is in the run for another command to be writing; its lock is still held)
                    self.lock_file.unlink(missing_ok=True)
                    if created:
                        self.root.rmdir()
        finally:
            os.close(handle)

    def _open_lock_file(self, create: bool) -> int | None:
        """A descriptor of RUN/.lock (made, with the run folder, when `create`), read-only where the run cannot
        be written, or None when there is none to open."""
        if create:
            self.root.mkdir(parents=True, exist_ok=True)
        try:
            return os.open(self.lock_file, os.O_RDWR | (os.O_CREAT if create else 0), 0o666)
        except FileNotFoundError:
            if create:
                raise
            return None
        except OSError as error:
            if error.errno not in (errno.EROFS, errno.EACCES, errno.EPERM):
                raise
        try:
            return os.open(self.lock_file, os.O_RDONLY)
        except FileNotFoundError:
            return None

    # -- config and run info ---------------------------------------------------------------------
    def saved_config(self) -> dict | None:
        """RUN/config.yaml as a mapping (None when there is none)."""
        if not self.config_file.exists():
            return None
        return read_yaml_file(self.config_file)

    def save_config(self, config: Config) -> None:
        atomic.write_text(self.config_file, dump_config(config))

    def run_info(self) -> dict[str, Any]:
        try:
            info = json.loads(self.run_info_file.read_text())
        except FileNotFoundError:
            raise InputError(f"{self.run_info_file}: missing; run `openhype preprocess SCENE RUN` first") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise InputError(f"{self.run_info_file}: not valid JSON ({error})") from None
        if not isinstance(info, dict) or "scene" not in info:
            raise InputError(f"{self.run_info_file}: no scene recorded; run `openhype preprocess SCENE RUN` again")
        return info

    def save_run_info(self, scene: Scene) -> None:
        atomic.write_json(self.run_info_file, {"scene": str(Path(scene.root).resolve()), "scene_source": scene.source,
                                               "downscale_factor": scene.downscale_factor})
        self._cache.pop("scene", None)

    def scene(self) -> Scene:
        """The scene the run was made from (RUN/run.json)."""
        if "scene" not in self._cache:
            from openhype.core.data import load_scene

            info = self.run_info()
            self._cache["scene"] = load_scene(Path(info["scene"]), downscale_factor=info.get("downscale_factor", 1))
        return self._cache["scene"]

    # -- preprocessing ---------------------------------------------------------------------------
    def preprocess_stamp(self) -> Stamp | None:
        return _read_stamp(self.preprocess_dir)

    def preprocess_current(self, key: str) -> bool:
        """Whether RUN/preprocess is complete and was made under `key`."""
        stamp = self.preprocess_stamp() if self.preprocess_dir.is_dir() else None
        manifest = read_manifest(self.preprocess_dir)
        if stamp is None or manifest is None or stamp.key != key:
            return False
        return all((self.preprocess_dir / entry["file"]).is_file()
                   for split in SPLITS for entry in manifest.get("splits", {}).get(split, []))

    @staticmethod
    def write_preprocess_stamp(folder: Path, key: str, manifest: dict[str, Any]) -> None:
        """Stamp a preprocess folder being filled (the digest is the key: the outputs follow from it)."""
        atomic.write_json(folder / STAMP, Stamp("preprocess", key, key, {}, {
            "masks": manifest["mask_generator"]["name"], "encoder": manifest["encoder"]["name"]}).to_json())

    def mask_data(self, splits: tuple[str, ...] = SPLITS) -> MaskData:
        """What preprocess wrote (only `splits` are read)."""
        key = ("mask_data", tuple(splits))
        if key not in self._cache:
            if self.preprocess_stamp() is None:
                raise InputError(f"{self.preprocess_dir}: missing or unfinished; run `openhype preprocess SCENE "
                                 f"{self.root}` first")
            self._cache[key] = load_mask_data(self.preprocess_dir, splits)
        return self._cache[key]

    def forget_inputs(self) -> None:
        """Drop every cached load (after a stage replaced what they came from)."""
        self._cache.clear()

    # -- auto-encoder ----------------------------------------------------------------------------
    def autoencoder_stamp(self) -> Stamp | None:
        return _read_stamp(self.autoencoder_dir)

    def save_autoencoder(self, model: HyperbolicAutoencoder, metadata: dict[str, Any], latents: MaskLatents,
                         key: str, inputs: dict[str, str], summary: dict[str, Any]) -> Stamp:
        """Write the auto-encoder, the latents and (last) their stamp, which keeps `summary`."""
        from openhype.core.latents import latents_to_bytes

        model_bytes = _torch_bytes(model.to_checkpoint(metadata))
        latent_bytes = latents_to_bytes(latents)
        stamp = Stamp("autoencoder", key, digest_of(model_bytes, latent_bytes), inputs, summary)
        with atomic.atomic_dir(self.autoencoder_dir) as folder:  # the old one stays whole until the swap
            atomic.write_bytes(folder / self.autoencoder_file.name, model_bytes)
            atomic.write_bytes(folder / self.latents_file.name, latent_bytes)
            atomic.write_json(folder / STAMP, stamp.to_json())
        for name in ("autoencoder", "latents"):
            self._cache.pop(name, None)
        return stamp

    def _current_autoencoder_stamp(self) -> Stamp:
        stamp = self.autoencoder_stamp()
        rerun = f"openhype train-ae {self.root}"
        if stamp is None:
            raise InputError(f"{self.autoencoder_dir}: missing or unfinished; run `{rerun}` first")
        preprocess = self.preprocess_stamp()
        if preprocess is None or stamp.inputs.get("preprocess") != preprocess.digest:
            raise InputError(f"{self.autoencoder_dir}: trained on other preprocessed masks than RUN/preprocess now "
                             f"holds; run `{rerun}` again")
        return stamp

    def autoencoder(self) -> HyperbolicAutoencoder:
        """The run's auto-encoder (eval mode), refused when stale."""
        if "autoencoder" not in self._cache:
            from hyperbolic.autoencoder import HyperbolicAutoencoder

            self._current_autoencoder_stamp()
            checkpoint = _load_torch(self.autoencoder_file, "auto-encoder checkpoint", f"openhype train-ae {self.root}")
            try:
                self._cache["autoencoder"] = HyperbolicAutoencoder.from_checkpoint(checkpoint)[0]
            except (KeyError, TypeError, ValueError, RuntimeError) as error:
                raise InputError(f"{self.autoencoder_file}: not an auto-encoder checkpoint ({error}); run "
                                 f"`openhype train-ae {self.root}` again") from None
        return self._cache["autoencoder"]

    def latents(self) -> MaskLatents:
        """Every train mask's latent and extrapolated target, refused when stale."""
        if "latents" not in self._cache:
            from openhype.core.latents import latents_from_bytes

            self._current_autoencoder_stamp()
            try:
                data = self.latents_file.read_bytes()
            except FileNotFoundError:
                raise InputError(f"{self.latents_file}: missing; run `openhype train-ae {self.root}` first") from None
            self._cache["latents"] = latents_from_bytes(data, str(self.latents_file))
        return self._cache["latents"]

    # -- fields ----------------------------------------------------------------------------------
    def field_stamp(self, name: str) -> Stamp | None:
        return _read_stamp(self.field_dir(name))

    def load_checkpoint(self, name: str) -> dict[str, Any] | None:
        path = self.checkpoint_file(name)
        if not path.exists():
            return None
        checkpoint = _load_torch(path, "training checkpoint", f"openhype train {self.root}")
        if not isinstance(checkpoint, dict) or "step" not in checkpoint:
            raise InputError(f"{path}: not a training checkpoint; delete it and train again")
        return checkpoint

    def save_checkpoint(self, name: str, checkpoint: dict[str, Any]) -> None:
        atomic.write_bytes(self.checkpoint_file(name), _torch_bytes(checkpoint))

    def save_field(self, name: str, kind: str, settings: dict[str, Any], field: SceneField,
                   summary: dict[str, Any], key: str, inputs: dict[str, str]) -> Stamp:
        """Write a trained field, its summary (train.json) and its stamp into a new folder that replaces
        field/NAME whole (with the training's checkpoint moved into it), so a finished field is never
        half replaced."""
        state = {name_: tensor.detach().cpu() for name_, tensor in field.state_dict().items()}
        field_bytes = _torch_bytes({"kind": kind, "config": settings, "state_dict": state})
        stamp = Stamp("field", key, digest_of(field_bytes), inputs, {"kind": kind, "steps": summary.get("steps")})
        with atomic.atomic_dir(self.field_dir(name)) as folder:
            atomic.write_bytes(folder / self.field_file(name).name, field_bytes)
            atomic.write_json(folder / self.train_info_file(name).name, summary)
            atomic.write_json(folder / STAMP, stamp.to_json())
            if self.checkpoint_file(name).exists():
                os.replace(self.checkpoint_file(name), folder / self.checkpoint_file(name).name)
        return stamp

    def current_field_stamp(self, name: str) -> Stamp:
        """The stamp of a finished field made from the run's current auto-encoder; `InputError` else."""
        stamp = self.field_stamp(name)
        rerun = f"openhype train {self.root} --field {name}"
        if stamp is None:
            raise InputError(f"{self.field_dir(name)}: no trained field; run `{rerun}` first")
        autoencoder = self._current_autoencoder_stamp()
        if stamp.inputs.get("autoencoder") != autoencoder.digest:
            raise InputError(f"{self.field_dir(name)}: trained on another auto-encoder than RUN/autoencoder now "
                             f"holds; run `{rerun}` again")
        return stamp

    def load_field(self, name: str, device: torch.device | str = "cpu") -> SceneField:
        """The trained field NAME, rebuilt with the settings it was trained with (eval mode)."""
        self.current_field_stamp(name)
        path = self.field_file(name)
        saved = _load_torch(path, "trained field", f"openhype train {self.root} --field {name}")
        try:
            kind, settings, state = saved["kind"], saved["config"], saved["state_dict"]
            field_config = section_from_dict(field_config_class(kind), settings, f"{path}: config")
            import torch

            torch.manual_seed(0)  # a builder may draw; its draws are overwritten by the state dict
            field = build_field(kind, field_config, self.scene().scene_init())
            # assigned, not copied: the field's tensors are the file's pages (read as they are used), so a
            # large splat is not held twice while it loads
            field.load_state_dict(state, assign=True)
        except (KeyError, TypeError, RuntimeError) as error:
            raise InputError(f"{path}: not a trained field of this run ({type(error).__name__}: {error}); train "
                             "it again") from None
        return field.to(device).eval()

    def train_info(self, name: str) -> dict[str, Any]:
        try:
            return json.loads(self.train_info_file(name).read_text())
        except FileNotFoundError:
            return {}
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise InputError(f"{self.train_info_file(name)}: not valid JSON; train the field again") from None

    # -- the decoded Gaussians -------------------------------------------------------------------
    def decoded_gaussians(self, name: str, features: str, key: str) -> dict[str, np.ndarray] | None:
        """The cached arrays (decoded, canonical, index) of field NAME's Gaussians made under stamp `key`, or
        None when there are none, they are unfinished or were made from something else (then rebuilt)."""
        import numpy as np

        folder = self.gaussian_cache_dir(name, features)
        stamp = _read_stamp(folder)
        if stamp is None or stamp.key != key:
            return None
        try:
            # memory-mapped copy-on-write: pages are read as scoring reaches them, and nothing writes back
            return {part: np.load(folder / f"{part}.npy", mmap_mode="c", allow_pickle=False) for part in CACHED_PARTS}
        except (OSError, ValueError):  # a damaged cache is only a cache: decode again
            return None

    def save_decoded_gaussians(self, name: str, features: str, key: str, inputs: dict[str, str],
                               arrays: dict[str, np.ndarray]) -> None:
        """Write the decoded Gaussians of field NAME as one folder that replaces the old one whole."""
        import numpy as np

        with atomic.atomic_dir(self.gaussian_cache_dir(name, features)) as folder:
            for part in CACHED_PARTS:
                with atomic.atomic_path(folder / f"{part}.npy") as temporary, open(temporary, "wb") as handle:
                    np.save(handle, arrays[part], allow_pickle=False)
            atomic.write_json(folder / STAMP, Stamp("decoded-gaussians", key, key, inputs).to_json())

    # -- results and records ---------------------------------------------------------------------
    def save_results(self, name: str, results: dict[str, Any], suite: str | None = None) -> Path:
        path = self.results_file(name, suite)
        atomic.write_json(path, results)
        return path

    def results_label_folder(self, name: str, suite: str) -> str | None:
        """The label folder that RUN/eval/NAME/results-SUITE.json was computed on, or None (no such file, or
        one that cannot be read: it is replaced)."""
        try:
            return str(json.loads(self.results_file(name, suite).read_text())["labels"]["folder"])
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def compare_record(self, unit: str) -> dict[str, Any] | None:
        try:
            record = json.loads(self.compare_record_file(unit).read_text())
        except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
            return None
        return record if isinstance(record, dict) else None

    def save_compare_record(self, unit: str, record: dict[str, Any]) -> None:
        atomic.write_json(self.compare_record_file(unit), record)

    def picture_file(self, name: str) -> Path:
        return self.pictures_dir / name
