"""Open Job Description job templates for a shot: map in chunks, stitch, render (``usdexpr job``).

:func:`chunk_ranges` cuts the driver's frames into chunks; :func:`shot_job`
makes the job template (specification ``jobtemplate-2023-09``) as plain data:

* step ``Map``: one task per chunk, the task parameter ``Frames`` (STRING) over
  the chunks' frame lists (``1-24``, ``25-48``, ...), each running ``usdexpr map
  --frames {{Task.Param.Frames}}`` into ``OutDir/shot.A-B.usda``;
* step ``Stitch``, after ``Map``: ``usdexpr stitch OutDir/shot.usda`` (value clips);
* step ``Render`` (optional), after ``Stitch``: one task per chunk, ``usdexpr
  render OutDir/shot.usda --frames {{Task.Param.Frames}} --out OutDir/frames``.

The subject, driver, output folder and the ``usdexpr`` executable are job
parameters, so one template serves any shot. The specification allows a
PATH parameter a default only inside the template's folder (relative to it);
the others have none, and :func:`job_parameters` gives the values to pass
(``openjd run job.json --job-param file://job.params.json``). Every command
reports ``openjd_progress`` lines (``--progress openjd``).
:func:`validate_template` checks a template with ``openjd-model`` when it is
installed (the ``farm`` extra).
"""

from pathlib import Path

from ..errors import DependencyError, InputError

__all__ = ["SPECIFICATION", "chunk_ranges", "shot_job", "job_parameters", "validate_template", "openjd_model_available"]

#: The Open Job Description template specification the templates follow.
SPECIFICATION = "jobtemplate-2023-09"


def chunk_ranges(frame_numbers, size):
    """Cut sorted frame numbers into chunks of ``size`` consecutive frames: ``["1-24", "25-48", ...]``.

    A run of frames the driver has without a hole is cut every ``size``
    frames; a hole in the numbering starts a new chunk. Each chunk is a
    frame list :func:`usdexpr.io.shot.parse_frame_list` reads (``A-B`` or ``A``).

    Parameters
    ----------
    frame_numbers : sequence of int
    size : int
        Frames per chunk, >= 1.

    Returns
    -------
    list of str
    """
    if int(size) < 1:
        raise InputError(f"--chunk {size}: valid: a number of frames >= 1")
    nums = sorted({int(f) for f in frame_numbers})
    if not nums:
        raise InputError("the driver has no frames to cut into chunks")
    chunks, cur = [], [nums[0]]
    for f in nums[1:]:
        if f == cur[-1] + 1 and len(cur) < size:
            cur.append(f)
        else:
            chunks.append(cur)
            cur = [f]
    chunks.append(cur)
    return [f"{c[0]}-{c[-1]}" if len(c) > 1 else f"{c[0]}" for c in chunks]


def _action(args):
    return {"actions": {"onRun": {"command": "{{Param.Usdexpr}}", "args": list(args)}}}


def _relative(path, folder):
    """``path`` relative to ``folder`` when it is inside it (as a default of a PATH parameter must be), else None."""
    path, folder = Path(path).resolve(), Path(folder).resolve()
    if path != folder and not path.is_relative_to(folder):
        return None
    return path.relative_to(folder).as_posix() or "."


def job_parameters(subject, driver, out_dir, executable="usdexpr"):
    """The job parameter values of :func:`shot_job`'s template: ``{name: value}`` with absolute paths.

    What ``openjd run --job-param file://FILE`` reads (a JSON object of names and values).
    """
    return {"Subject": str(Path(subject).resolve()), "Driver": str(Path(driver).resolve()),
            "OutDir": str(Path(out_dir).resolve()), "Usdexpr": str(executable)}


def shot_job(subject, driver, out_dir, chunks, template_dir, render=False, map_args=(), render_args=(), name=None,
             executable="usdexpr"):
    """The Open Job Description job template of a chunked shot (a dict, JSON-ready).

    Parameters
    ----------
    subject, driver, out_dir : str or Path
        Defaults of the job parameters ``Subject``, ``Driver``, ``OutDir``.
    template_dir : str or Path
        The folder the template is written to: a path inside it is its parameter's default,
        relative to it.
    chunks : list of str
        The ``Frames`` task parameter's values (:func:`chunk_ranges`).
    render : bool
        Add the ``Render`` step.
    map_args, render_args : sequence of str
        Further arguments of every ``usdexpr map`` / ``usdexpr render`` (``--smooth 1.5``, ``--size WxH``).
    name : str or None
        The job's name (default ``usdexpr shot <out_dir name>``).
    executable : str
        Default of the ``Usdexpr`` job parameter: how workers run usdexpr.

    Returns
    -------
    dict
    """
    if not chunks:
        raise InputError("a job needs at least one chunk of frames")
    frames_param = {"taskParameterDefinitions": [{"name": "Frames", "type": "STRING", "range": list(chunks)}]}
    shot = "{{Param.OutDir}}/shot.usda"
    steps = [
        {"name": "Map", "parameterSpace": frames_param,
         "script": _action(["map", "--subject", "{{Param.Subject}}", "--driver", "{{Param.Driver}}", "--out", shot,
                            "--frames", "{{Task.Param.Frames}}", "--progress", "openjd", *map_args])},
        {"name": "Stitch", "dependencies": [{"dependsOn": "Map"}],
         "script": _action(["stitch", shot])},
    ]
    if render:
        steps.append({"name": "Render", "dependencies": [{"dependsOn": "Stitch"}], "parameterSpace": frames_param,
                      "script": _action(["render", shot, "--out", "{{Param.OutDir}}/frames", "--frames",
                                         "{{Task.Param.Frames}}", "--progress", "openjd", *render_args])})
    out_dir = Path(out_dir)
    return {
        "specificationVersion": SPECIFICATION,
        "name": name or f"usdexpr shot {out_dir.resolve().name}",
        "description": f"usdexpr: map {len(chunks)} chunks of the driver onto the subject, stitch them into "
                       "OutDir/shot.usda (value clips)" + (", render OutDir/frames" if render else ""),
        "parameterDefinitions": [
            _path_param("Subject", "FILE", "IN", "subject asset (usdexpr build)", subject, template_dir),
            _path_param("Driver", "FILE", "IN", "driver stage (usdexpr import-curves)", driver, template_dir),
            _path_param("OutDir", "DIRECTORY", "OUT", "where shot.usda, its chunks, textures/ and frames/ go",
                        out_dir, template_dir),
            {"name": "Usdexpr", "type": "STRING", "description": "the usdexpr executable on the workers",
             "default": str(executable)},
        ],
        "steps": steps,
    }


def _path_param(name, kind, flow, description, value, template_dir):
    param = {"name": name, "type": "PATH", "objectType": kind, "dataFlow": flow, "description": description}
    rel = _relative(value, template_dir)
    if rel is not None:
        param["default"] = rel
    return param


def openjd_model_available():
    """True when the ``openjd-model`` package (the ``farm`` extra) can be imported."""
    try:
        import openjd.model  # noqa: F401
    except ImportError:
        return False
    return True


def validate_template(template, values, source="the job template"):
    """Check ``template`` against the Open Job Description specification with ``openjd-model``.

    Decodes it and instantiates the job with ``values`` (which checks the
    format strings and the task parameter ranges).

    Parameters
    ----------
    template : dict
    values : dict of str to str
        Job parameter values (:func:`job_parameters`).

    Returns
    -------
    int
        The number of tasks of the job.

    Raises
    ------
    DependencyError
        ``openjd-model`` is not installed.
    InputError
        The template is not a valid job template (the model's message).
    """
    try:
        from openjd.model import DecodeValidationError, ParameterValue, ParameterValueType, create_job, \
            decode_job_template
    except ImportError:
        raise DependencyError("validating a job template needs the optional package openjd-model "
                              "(pip install 'usdexpr[farm]')") from None
    try:
        tmpl = decode_job_template(template=template)
        types = {p["name"]: p["type"] for p in template.get("parameterDefinitions", [])}
        job = create_job(job_template=tmpl, job_parameter_values={
            k: ParameterValue(type=ParameterValueType(types[k]), value=str(v)) for k, v in values.items()
            if k in types})
    except (DecodeValidationError, ValueError) as exc:
        first = str(exc).strip().splitlines()
        raise InputError(f"{source}: not a valid Open Job Description template ({' '.join(first[:3])})") from None
    tasks = 0
    for step in job.steps:
        space = step.parameterSpace
        tasks += 1 if space is None else len(space.taskParameterDefinitions[next(iter(
            space.taskParameterDefinitions))].range)
    return tasks
