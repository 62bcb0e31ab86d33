"""A Foxglove layout for a rig, built with the SDK's layout types (foxglove.layouts).

Per binding: its outputs fed back to the vehicle (the hardware, rescaled) against the prototype
model under the same inputs, its inputs in both domains, the coordinator's shadow states (SOC,
...); then the events (Log panel), the status table and a service call panel for switching. The
topics are those of `hilmesh view` and of `hilmesh log export --format foxglove`, so the same
layout opens a live rig and its recordings (the status exists live only).
"""

from __future__ import annotations

from typing import Any

from hilmesh.components import registry
from hilmesh.display import schemas
from hilmesh.mesh.keys import Keys
from hilmesh.rig import Rig
from hilmesh.view.services import service_name

HARDWARE = "#1f77b4"
MODEL = "#ff7f0e"


def _words(spec: Any, name: str) -> str:
    v = spec.variable(name)
    unit = "" if v.unit in ("1", "") else f" ({v.unit})"
    return f"{v.description or name}{unit}"


def build_layout(rig: Rig) -> Any:
    """The layout of `rig` as a `foxglove.layouts.Layout`: the bindings' plots beside the side
    column (events, status, switching)."""
    import foxglove.layouts as fl

    plots: list[Any] = []
    for name, b in rig.bindings.items():
        spec = registry.spec(b.component)
        plots += [_output_plot(fl, rig, name, spec, out) for out in spec.outputs]
        plots += [_input_plot(fl, rig, name, spec, inp, b.station) for inp in spec.inputs]
        plots += _state_plots(fl, rig, name, spec, b.station)
    main = fl.SplitContainer(
        direction="column", items=[fl.SplitItem(proportion=1, content=p) for p in plots]
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=3, content=main),
                fl.SplitItem(proportion=1, content=_side(fl, rig)),
            ],
        )
    )


def _output_plot(fl: Any, rig: Rig, name: str, spec: Any, out: str) -> Any:
    """One output fed back to the vehicle (hardware, rescaled) against the prototype model."""
    k = f"/hil/{rig.name}"
    return fl.PlotPanel(
        title=f"{name}: {_words(spec, out)}, hardware vs prototype model",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(
                    value=f"{k}/sim/{name}/out.{schemas.SIGNALS}.{out}",
                    label="fed back (hardware, rescaled; model on a fault)",
                    color=HARDWARE,
                    line_size=1.5,
                ),
                fl.PlotSeries(
                    value=f"{k}/sim/{name}/model.{schemas.SIGNALS}.{out}",
                    label="prototype model",
                    color=MODEL,
                    line_size=1.0,
                    line_style="dashed",
                ),
            ],
            show_legend=True,
            legend_display="top",
            is_synced=True,
            y_axis_label=_words(spec, out),
        ),
    )


def _input_plot(fl: Any, rig: Rig, name: str, spec: Any, inp: str, station: str | None) -> Any:
    """One input in both domains: the sim host's, and the station's command (right axis)."""
    k = f"/hil/{rig.name}"
    series = [
        fl.PlotSeries(
            value=f"{k}/sim/{name}/in.{schemas.SIGNALS}.{inp}",
            label="prototype (sim host)",
            color=MODEL,
        )
    ]
    if station:
        series.append(
            fl.PlotSeries(
                value=f"{k}/station/{station}/cmd.{schemas.SIGNALS}.{inp}",
                label=f"hardware command ({station}, right axis)",
                color=HARDWARE,
                use_right_y_axis=True,
            )
        )
    return fl.PlotPanel(
        title=f"{name}: {_words(spec, inp)}",
        config=fl.PlotConfig(
            paths=series,
            show_legend=True,
            legend_display="top",
            is_synced=True,
            y_axis_label=f"prototype {_words(spec, inp)}",
            right_y_axis=fl.PlotRightAxis(label="hardware") if station else None,
        ),
    )


def _state_plots(fl: Any, rig: Rig, name: str, spec: Any, station: str | None) -> list[Any]:
    """The shadow's dimensionless states (SOC, ...) against the instrument's, where it tells."""
    states = spec.names("state")
    shown = [st for st in states if spec.variable(st).unit in ("1", "")]
    topic = schemas.topic(Keys(rig.name).sim_state(name))
    series = [
        fl.PlotSeries(
            value=f"{topic}.{schemas.SIGNALS}.{st}", label=f"prototype model {st}", color=MODEL
        )
        for st in shown
    ]
    if station:
        series += [
            fl.PlotSeries(
                value=f"/hil/{rig.name}/view/status.stations.{station}.driver_state.{st}",
                label=f"instrument {st} (where it tells, live)",
                color=HARDWARE,
            )
            for st in shown
        ]
    if not series:
        return []
    return [
        fl.PlotPanel(
            title=f"{name}: state ({', '.join(states)})",
            config=fl.PlotConfig(
                paths=series, show_legend=True, legend_display="top", is_synced=True
            ),
        )
    ]


def _side(fl: Any, rig: Rig) -> Any:
    """The side column: the events (Log panel), the status, a call to switch a binding."""
    first = next(iter(rig.bindings), "")
    return fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(
                proportion=2,
                content=fl.LogPanel(
                    title="events",
                    config=fl.LogConfig(
                        topic_to_render=schemas.events_topic(rig.name),
                        show_level=True,
                        show_name=True,
                        show_time=True,
                    ),
                ),
            ),
            fl.SplitItem(
                proportion=2,
                content=fl.RawMessagesPanel(
                    title="status (bindings, stations, view)",
                    config=fl.RawMessagesConfig(
                        topic_path=schemas.status_topic(rig.name), expansion="all"
                    ),
                ),
            ),
            fl.SplitItem(
                proportion=1,
                content=fl.ServiceCallPanel(
                    title="switch a binding",
                    config=fl.ServiceCallConfig(
                        service_name=service_name(rig.name, "switch"),
                        request_payload=f'{{"binding": "{first}", "to": "model"}}',
                        button_text="switch",
                        timeout_seconds=5,
                    ),
                ),
            ),
        ],
    )


def layout_json(rig: Rig) -> str:
    """The layout as JSON, indented, for a file beside the rig."""
    import json

    return json.dumps(json.loads(build_layout(rig).to_json()), indent=2) + "\n"


def topics_of(layout: Any) -> set[str]:
    """Every topic a layout's JSON names (for checking it against what the view serves)."""
    import json

    found: set[str] = set()

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                if key in ("value", "topicPath", "topicToRender") and isinstance(value, str):
                    found.add(_topic(value))
                walk(value)
        elif isinstance(node, list):
            for item in node:
                walk(item)

    walk(json.loads(layout) if isinstance(layout, str) else layout)
    return found


def _topic(path: str) -> str:
    """`/hil/demo/sim/battery/out.signals.V` -> `/hil/demo/sim/battery/out`."""
    return path.split(".", 1)[0]
