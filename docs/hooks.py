"""MkDocs hook: generate the site's pages from the package itself at build time.

* ``index.md`` is the README;
* ``envs/<id>.md``, one page per registered id: the registration (entry point, time
  limit), the spaces and control period of an env made with the registered defaults
  (and with ``normalize_actions=True``), the ``info`` keys of an actual step, and the
  env class' docstring (Description, Action/Observation Space, Rewards, ...);
* ``experiments/...``, one page per experiment of ``nmpc-gym``: the command, what it
  reproduces (the experiment's help line and module docstring), its ``--help`` and the
  figure (``docs/figures/<command>/<name>*.png``, made by ``docs/make_figures.sh``);
* ``benchmarks.md`` and ``api/<module>.md`` (mkdocstrings reads the docstrings).

Nothing here restates a fact of the package: every number and name is read from it.
"""

from __future__ import annotations

import contextlib
import importlib
import inspect
import io
import sys
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

sys.path.insert(0, str(Path(__file__).resolve().parent))
from griffe_doctest import rst_to_md

ROOT = Path(__file__).resolve().parent.parent
FIGURES = ROOT / "docs" / "figures"

#: ``api/<page>.md`` -> modules documented on it.
API = {
    "envs": ["nmpc_gym.envs.base", "nmpc_gym.envs.pendubot", "nmpc_gym.envs.quadrotor",
             "nmpc_gym.envs.obstacles", "nmpc_gym.envs.rendering"],
    "models": ["nmpc_gym.models.base", "nmpc_gym.models.pendubot", "nmpc_gym.models.quadrotor"],
    "nmpc": ["nmpc_gym.nmpc.ocp", "nmpc_gym.nmpc.solver", "nmpc_gym.nmpc.trajopt"],
    "safety": ["nmpc_gym.safety"],
    "wrappers": ["nmpc_gym.wrappers.safety_filter", "nmpc_gym.wrappers.delay",
                 "nmpc_gym.wrappers.shaping"],
    "policies": ["nmpc_gym.policies.registry", "nmpc_gym.policies.mlp",
                 "nmpc_gym.policies.adapters", "nmpc_gym.policies.lqr"],
    "control": ["nmpc_gym.control.predictor"],
    "presets": ["nmpc_gym.presets.pendubot", "nmpc_gym.presets.crazyflie"],
    "evaluation": ["nmpc_gym.evaluation.swingup", "nmpc_gym.evaluation.tracking"],
    "experiments": ["nmpc_gym.experiments.common", "nmpc_gym.experiments.video"],
}  # fmt: skip


def _space(space: Any) -> str:
    """A space on one line (a Box with per-entry bounds lists them)."""
    import numpy as np

    low, high = getattr(space, "low", None), getattr(space, "high", None)
    if low is None or (np.all(low == low.flat[0]) and np.all(high == high.flat[0])):
        return f"`{space}`"
    fmt = {"max_line_width": 10**6, "separator": ", "}
    return (f"`Box(low={np.array2string(low, **fmt)}, high={np.array2string(high, **fmt)}, "
            f"shape={space.shape}, {space.dtype})`")  # fmt: skip


def _slug(env_id: str) -> str:
    return env_id.split("/", 1)[1].lower()


def _help_text(main: Any, argv: list[str]) -> str:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.suppress(SystemExit):
        main(argv)
    return buf.getvalue().rstrip()


def _figures(sub: str, stem: str, page_depth: int) -> str:
    """Markdown images of ``docs/figures/<sub>/<stem>*.png`` (relative to the page)."""
    folder = FIGURES / sub
    pngs = sorted(folder.glob(f"{stem}*.png")) if folder.is_dir() else []
    if not pngs:
        return "*(no figure shipped with the docs; run the command above)*\n"
    up = "../" * page_depth
    caption = (
        (FIGURES / sub / "COMMAND").read_text().strip() if (folder / "COMMAND").exists() else ""
    )
    lines = [f"![{p.stem}]({up}figures/{sub}/{p.name})\n" for p in pngs]
    if caption:
        lines.append(f"\n*Made with `{caption}` on the development machine.*\n")
    return "\n".join(lines)


# ------------------------------------------------------------------------- pages
def index_page() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    return text.replace("<!-- test-command -->\n", "")


def env_page(env_id: str) -> str:
    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    import nmpc_gym

    gym.register_envs(nmpc_gym)
    spec = gym.spec(env_id)
    creator = load_env_creator(spec.entry_point)
    filtered = not inspect.isclass(creator)
    kwargs: dict[str, Any] = {}
    if filtered and "filter_kwargs" in inspect.signature(creator).parameters:
        kwargs = {"filter_kwargs": {"codegen": False}}  # no compiler needed for the docs
    env = gym.make(env_id, **kwargs)
    base = env.unwrapped
    env.reset(seed=0)
    *_, info = env.step(env.action_space.sample())
    try:
        norm_space = _space(gym.make(env_id, normalize_actions=True, **kwargs).action_space)
    except TypeError:
        norm_space = "not supported"
    kw = ", ".join(f"{k}={v!r}" for k, v in spec.kwargs.items())
    rows = [
        ("entry point", f"`{spec.entry_point}`" + (f" with `{kw}`" if kw else "")),
        ("make", f'`gym.make("{env_id}")`'),
        ("max_episode_steps", f"{spec.max_episode_steps} ({spec.max_episode_steps * base.dt:g} s)"),
        ("control period `dt`", f"{base.dt:g} s ({base.substeps} ERK4 sub-steps)"),
        (
            "model",
            f"`{type(base.model).__name__}` ({base.model.nx} states, {base.model.nu} inputs)",
        ),
        ("action space", _space(env.action_space)),
        ("action space, `normalize_actions=True`", norm_space),
        ("observation space", _space(env.observation_space)),
        ("render modes", ", ".join(f"`{m}`" for m in base.metadata["render_modes"])),
        ("info keys after a step", ", ".join(f"`{k}`" for k in sorted(info))),
    ]
    env.close()
    doc = inspect.getdoc(creator) or ""
    if filtered and "env_id" in spec.kwargs:
        inner = gym.spec(spec.kwargs["env_id"])
        doc = (f"The raw env [`{inner.id}`]({_slug(inner.id)}.md) behind "
               f"`NMPCSafetyFilter` (the action is the proposal).\n\n" + doc)  # fmt: skip
    table = "| | |\n|---|---|\n" + "\n".join(f"| {a} | {b} |" for a, b in rows)
    title = doc.split("\n", 1)[0]
    body = doc.split("\n", 1)[1] if "\n" in doc else ""
    return (
        f"# {env_id}\n\n{rst_to_md(title)}\n\n"
        "Generated from the registration and an env made with its defaults:\n\n"
        f"{table}\n\n{rst_to_md(body)}\n"
    )


def experiment_pages() -> dict[str, str]:
    """``path -> markdown`` of every ``nmpc-gym`` experiment page."""
    from nmpc_gym.experiments import crazyflie, obstacles, swingup

    pages: dict[str, str] = {}
    doc = inspect.getdoc(swingup) or ""
    pages["experiments/swingup.md"] = (
        "# Swing-up (thesis ch. 4)\n\n"
        "```bash\nnmpc-gym swingup --episodes 100 --out out/swingup [--video]\n```\n\n"
        f"{rst_to_md(doc)}\n\n## Figures\n\n{_figures('swingup', 'swingup', 1)}\n"
        f"## Options\n\n```text\n{_help_text(swingup.main, ['--help'])}\n```\n"
    )
    for command, package, chapter in (("crazyflie", crazyflie, 5), ("obstacles", obstacles, 6)):
        for name, exp in package.EXPERIMENTS.items():
            module = importlib.import_module(f"{package.__name__}.{exp.module}")
            mdoc = rst_to_md(inspect.getdoc(module) or "")
            pages[f"experiments/{command}/{name}.md"] = (
                f"# {command} {name} (thesis ch. {chapter})\n\n"
                f"```bash\nnmpc-gym {command} {name} --out results/{command} [--quick]\n```\n\n"
                f"**What it reproduces:** {rst_to_md(exp.help)}.\n\n"
                f"{mdoc}\n\n## Figure\n\n{_figures(command, name, 2)}\n"
                f"Files: `{name}.png`, `{name}.json` (strict JSON), `{name}.csv`. "
                f"Options: `nmpc-gym {command} --help`; the chapter's overview: "
                f"`{package.__name__}`.\n"
            )
    return pages


def benchmarks_page() -> str:
    from nmpc_gym.benchmarks import BENCHMARKS

    rows = "\n".join(f"| `nmpc-gym bench {n}` | {s} |" for n, s in BENCHMARKS.items())
    return (
        "# Benchmarks\n\nShipped with the package (`nmpc_gym.benchmarks`); each prints medians "
        "and 99th percentiles with a ratio against a baseline measured in the same process. "
        "`nmpc-gym bench NAME --help` lists a benchmark's options.\n\n"
        f"| command | what it measures |\n|---|---|\n{rows}\n"
    )


def api_page(name: str, modules: list[str]) -> str:
    blocks = "\n\n".join(f"::: {m}" for m in modules)
    return f"# `nmpc_gym.{name}`\n\n{blocks}\n"


def all_pages() -> dict[str, str]:
    from nmpc_gym._registration import ENV_IDS

    pages = {"index.md": index_page()}
    env_rows = []
    for env_id in ENV_IDS:
        pages[f"envs/{_slug(env_id)}.md"] = env_page(env_id)
        env_rows.append(f"| [`{env_id}`]({_slug(env_id)}.md) |")
    pages["envs/index.md"] = (
        "# Environments\n\nEvery id registered at `import nmpc_gym` (generated from the "
        "registry and each env's docstring).\n\n| id |\n|---|\n" + "\n".join(env_rows) + "\n"
    )
    exp = experiment_pages()
    pages.update(exp)
    listing = "\n".join(f"* [{p.split('/', 1)[1][:-3]}]({p.split('/', 1)[1]})" for p in exp)
    pages["experiments/index.md"] = (
        "# Experiments\n\nOne command each; every experiment writes its PNG figure and strict "
        f"JSON / CSV numbers to `--out`.\n\n{listing}\n"
    )
    pages["benchmarks.md"] = benchmarks_page()
    for name, modules in API.items():
        pages[f"api/{name}.md"] = api_page(name, modules)
    pages["api/index.md"] = "# API reference\n\n" + "\n".join(
        f"* [`nmpc_gym.{n}`]({n}.md)" for n in API
    ) + "\n"  # fmt: skip
    return pages


_PAGES: dict[str, str] = {}


def _title(markdown: str) -> str:
    first = markdown.split("\n", 1)[0]
    return first.lstrip("# ").strip().strip("`") if first.startswith("# ") else ""


def on_config(config: Any) -> Any:
    """Generate the pages once and lay out the navigation: home, environments,
    experiments, benchmarks, API (each section's pages in the package's order)."""
    _PAGES.clear()
    _PAGES.update(all_pages())

    def section(prefix: str) -> list[Any]:
        paths = [p for p in _PAGES if p.startswith(prefix)]
        paths.sort(key=lambda p: not p.endswith("index.md"))  # the overview first
        out: list[Any] = []
        groups: dict[str, list[Any]] = {}
        for path in paths:
            parts = path[len(prefix) :].split("/")
            if len(parts) == 2:  # experiments/<command>/<name>.md
                groups.setdefault(parts[0], []).append({parts[1][:-3]: path})
                if len(groups[parts[0]]) == 1:
                    out.append({parts[0]: groups[parts[0]]})
            else:
                out.append({_title(_PAGES[path]) or path: path})
        return out

    config["nav"] = [
        {"Home": "index.md"},
        {"Environments": section("envs/")},
        {"Experiments": section("experiments/")},
        {"Benchmarks": "benchmarks.md"},
        {"API reference": section("api/")},
    ]
    return config


def on_files(files: Files, config: Any) -> Files:
    """Add the generated pages (mkdocs >= 1.6: ``File.generated``)."""
    for path, content in (_PAGES or all_pages()).items():
        old = files.get_file_from_path(path)
        if old is not None:
            files.remove(old)
        files.append(File.generated(config, path, content=content))
    return files
