"""The `openhype` console script: one sub-command per verb.

Each verb is a module `openhype.verbs.NAME` with a docstring (its help), `add_arguments(parser)` and
`run(args) -> None`. A verb raises `InputError` for bad input; this module turns it into one line on
stderr and exit code 2 (`errors.exit_code`; 3 for out of memory: a refusal or an allocator's failure). Heavy
imports stay inside each verb's `run`, so `openhype --help` is quick.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import sys

from openhype.core.allocator import keep_freed_memory
from openhype.core.errors import EXIT_BAD_INPUT, EXIT_OUT_OF_MEMORY, InputError, exit_code

# verb name -> module; the order is the order of `openhype --help`.
VERBS: dict[str, str] = {
    "synth": "openhype.verbs.synth",
    "preprocess": "openhype.verbs.preprocess",
    "scene-info": "openhype.verbs.scene_info",
    "train-ae": "openhype.verbs.train_ae",
    "train": "openhype.verbs.train",
    "eval": "openhype.verbs.eval",
    "query": "openhype.verbs.query",
    "render": "openhype.verbs.render",
    "segment": "openhype.verbs.segment",
    "export": "openhype.verbs.export",
    "view": "openhype.verbs.view",
    "compare": "openhype.verbs.compare",
    "sweep": "openhype.verbs.sweep",
    "demo": "openhype.verbs.demo",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="openhype",
        description="Hierarchical open-vocabulary 3D scene understanding in hyperbolic space.",
    )
    subparsers = parser.add_subparsers(dest="verb", metavar="VERB")
    subparsers.required = True
    for name, module_name in VERBS.items():
        module = importlib.import_module(module_name)
        summary = (module.__doc__ or "").strip().splitlines()[0]
        sub = subparsers.add_parser(name, help=summary, description=(module.__doc__ or "").strip(),
                                    formatter_class=argparse.RawDescriptionHelpFormatter)
        sub.add_argument("--config", metavar="FILE.yaml", help="a config file (see configs/)")
        sub.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                         dest="overrides", help="override one config key, e.g. field.kind=nerf (repeatable)")
        module.add_arguments(sub)
        sub.set_defaults(run=module.run)
    return parser


# the errors of the place a command writes to, not of the command: reported in one line like bad input
STORAGE_ERRORS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    keep_freed_memory()
    try:
        args.run(args)
    except InputError as error:
        print(f"openhype {args.verb}: error: {error}", file=sys.stderr)
        return exit_code(error)
    except KeyboardInterrupt:
        print(f"openhype {args.verb}: interrupted", file=sys.stderr)
        return 130
    except (MemoryError, RuntimeError) as error:  # an allocator's failure: one line; the writes are atomic
        from openhype.core.memory_limits import out_of_memory, out_of_memory_line

        if not out_of_memory(error):
            raise
        print(f"openhype {args.verb}: error: {out_of_memory_line(error)}", file=sys.stderr)
        return EXIT_OUT_OF_MEMORY
    except OSError as error:  # a full disk, a read-only or forbidden place: one line, the writes are atomic
        if error.errno not in STORAGE_ERRORS:
            raise
        print(f"openhype {args.verb}: error: {error.filename or 'a file'}: cannot write ({error.strerror}); "
              "what was there before is unchanged", file=sys.stderr)
        return EXIT_BAD_INPUT
    return 0


if __name__ == "__main__":
    sys.exit(main())
