"""Write an Open Job Description job for a shot: map in chunks, stitch, render.

The job template (JSON, specification jobtemplate-2023-09) has a Map step
with one task per chunk of --chunk N frames of the driver (the task
parameter Frames over the chunks' frame lists), a Stitch step after it
(value clips: OUT/shot.usda), and with --render a Render step after that, one
task per chunk, into OUT/frames. The subject, driver, output folder and the
usdexpr executable on the workers are job parameters, so the same template
runs elsewhere with other values; their values here are written beside it,
to DIR/job.params.json (Open Job Description lets a path parameter default
only to a path inside the template's folder). Every task reports openjd_progress lines.

Run it here with Open Job Description's CLI (pip install openjd-cli):
`openjd run DIR/job.json --job-param file://DIR/job.params.json --step Stitch
--run-dependencies`
runs Map's tasks and then Stitch (`--step Render` everything). Submit it to a farm that runs Open Job
Description, such as AWS Deadline Cloud (`deadline bundle submit`, with the
template in a job bundle folder), with the paths the workers see as
parameters. The template is validated with openjd-model when it is installed
(`pip install 'usdexpr[farm]'`). --template FILE writes it elsewhere; `-`
prints it on stdout. --json prints one object: the template written, the
chunks, the task count, whether it was validated.
"""

NAME = "job"
HELP = "write an Open Job Description job template: map in chunks, stitch, render (for farms, openjd run)"
ORDER = 52
EXAMPLES = (
    "usdexpr job --subject subject/subject.usda --driver driver.usda --out shot --chunk 24",
    "usdexpr job --subject subject/subject.usda --driver driver.usda --out shot --chunk 24 --render && "
    "openjd run shot/job.json --job-param file://shot/job.params.json --step Render --run-dependencies",
    "usdexpr job --subject s.usda --driver d.usda --out shot --chunk 12 --smooth 1.5 --template - > job.json",
)


def add_arguments(p):
    from ._common import add_json_argument, size_type, smooth_type

    p.add_argument("--subject", required=True, help="subject asset (usdexpr build)")
    p.add_argument("--driver", required=True, help="driver stage (usdexpr import-curves)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="the job's output folder: shot.usda, its chunks, textures/, frames/")
    p.add_argument("--chunk", type=int, default=24, metavar="N", help="frames per map task (default %(default)s)")
    p.add_argument("--render", action="store_true", help="add a Render step (one task per chunk) after Stitch")
    p.add_argument("--template", default=None, metavar="FILE",
                   help="where to write the template (default DIR/job.json; - for stdout)")
    p.add_argument("--usdexpr", default="usdexpr", metavar="EXE",
                   help="how the workers run usdexpr (the Usdexpr job parameter's default; default %(default)s)")
    g = p.add_argument_group("passed to every usdexpr map / render task")
    g.add_argument("--smooth", type=smooth_type, default=None, metavar="SIGMA", help="map --smooth")
    g.add_argument("--head-pose", choices=("3d", "2d"), default=None, help="map --head-pose")
    g.add_argument("--method", default=None, help="map --method")
    g.add_argument("--camera", default=None, metavar="FILE.json", help="map --camera (made absolute)")
    g.add_argument("--size", type=size_type(), default=None, metavar="WxH", help="render --size")
    add_json_argument(p, "the template written, the chunks, the task count, whether it was validated")


def main(args):
    import json
    from pathlib import Path

    from ..errors import InputError
    from ..io.atomic import write_text
    from ..io.driver import read_driver
    from ..pipeline.job import chunk_ranges, job_parameters, openjd_model_available, shot_job, validate_template
    from ._common import print_json, refuse_stdio

    refuse_stdio(args, "subject", "driver", "out", "camera")
    if args.chunk < 1:
        args._parser.error(f"--chunk {args.chunk}: valid: a number of frames >= 1")
    if not Path(args.subject).is_file():
        raise InputError(f"{args.subject}: subject asset does not exist; make one with usdexpr build")
    track = read_driver(args.driver)
    chunks = chunk_ranges(track.frame_numbers, args.chunk)
    map_args = []
    for flag, value in (("--smooth", args.smooth), ("--head-pose", args.head_pose), ("--method", args.method),
                        ("--camera", None if args.camera is None else str(Path(args.camera).resolve()))):
        if value is not None:
            map_args += [flag, str(value)]
    render_args = ["--size", f"{args.size[0]}x{args.size[1]}"] if args.size else []
    path = Path(args.template) if args.template not in (None, "-") else Path(args.out) / "job.json"
    template = shot_job(args.subject, args.driver, args.out, chunks, path.parent, render=args.render,
                        map_args=map_args, render_args=render_args, executable=args.usdexpr)
    values = job_parameters(args.subject, args.driver, args.out, args.usdexpr)
    tasks = None
    validated = openjd_model_available()
    if validated:
        tasks = validate_template(template, values)
    text = json.dumps(template, indent=2) + "\n"
    if args.template == "-":
        print(text, end="")
        return 0
    params = path.with_name(f"{path.stem}.params.json")
    write_text(params, json.dumps(values, indent=2) + "\n")
    write_text(path, text)
    info = {"command": "job", "template": path, "parameters": params, "chunks": chunks,
            "steps": [s["name"] for s in template["steps"]],
            "tasks": tasks if tasks is not None else len(chunks) * (1 + args.render) + 1, "validated": validated,
            "frames": len(track.frame_numbers)}
    if args.json:
        print_json(info)
        return 0
    note = "" if validated else " (not validated: pip install openjd-model)"
    print(f"{path}: Open Job Description job, {len(chunks)} chunks of up to {args.chunk} frames, steps "
          f"{', '.join(info['steps'])} ({info['tasks']} tasks){note}")
    print(f"run it here with: openjd run {path} --job-param file://{params} --step {info['steps'][-1]} "
          "--run-dependencies")
    return 0
