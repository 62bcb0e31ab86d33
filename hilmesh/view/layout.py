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
from hilmesh.mesh.keys import Keys
from hilmesh.rig import Rig
from hilmesh.view import schemas
from hilmesh.view.services import service_name

HARDWARE = "#1f77b4"
MODEL = "#ff7f0e"


def _words(spec: Any, name: str) -> str:
    v = spec.variable(name)
    unit = "" if v.unit in ("1", "") else f" ({v.unit})"
    return f"{v.description or name}{unit}"


def build_layout(rig: Rig) -> Any:
    """The layout of `rig` as a `foxglove.layouts.Layout`."""
    import foxglove.layouts as fl

    k = f"/hil/{rig.name}"
    plots: list[Any] = []
    for name, b in rig.bindings.items():
        spec = registry.spec(b.component)
        for out in spec.outputs:
            plots.append(
                fl.PlotPanel(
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
            )
        for inp in spec.inputs:
            series = [
                fl.PlotSeries(
                    value=f"{k}/sim/{name}/in.{schemas.SIGNALS}.{inp}",
                    label="prototype (sim host)",
                    color=MODEL,
                )
            ]
            if b.station:
                series.append(
                    fl.PlotSeries(
                        value=f"{k}/station/{b.station}/cmd.{schemas.SIGNALS}.{inp}",
                        label=f"hardware command ({b.station}, right axis)",
                        color=HARDWARE,
                        use_right_y_axis=True,
                    )
                )
            plots.append(
                fl.PlotPanel(
                    title=f"{name}: {_words(spec, inp)}",
                    config=fl.PlotConfig(
                        paths=series,
                        show_legend=True,
                        legend_display="top",
                        is_synced=True,
                        y_axis_label=f"prototype {_words(spec, inp)}",
                        right_y_axis=fl.PlotRightAxis(label="hardware") if b.station else None,
                    ),
                )
            )
        states = spec.names("state")
        if states:
            series = [
                fl.PlotSeries(
                    value=f"{schemas.topic(Keys(rig.name).sim_state(name))}.{schemas.SIGNALS}.{st}",
                    label=f"prototype model {st}",
                    color=MODEL,
                )
                for st in states
                if spec.variable(st).unit in ("1", "")
            ]
            if b.station:
                series += [
                    fl.PlotSeries(
                        value=f"{k}/view/status.stations.{b.station}.driver_state.{st}",
                        label=f"instrument {st} (where it tells, live)",
                        color=HARDWARE,
                    )
                    for st in states
                    if spec.variable(st).unit in ("1", "")
                ]
            if series:
                plots.append(
                    fl.PlotPanel(
                        title=f"{name}: state ({', '.join(states)})",
                        config=fl.PlotConfig(
                            paths=series, show_legend=True, legend_display="top", is_synced=True
                        ),
                    )
                )
    first = next(iter(rig.bindings), "")
    side = fl.SplitContainer(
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
    main = fl.SplitContainer(
        direction="column", items=[fl.SplitItem(proportion=1, content=p) for p in plots]
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=3, content=main),
                fl.SplitItem(proportion=1, content=side),
            ],
        )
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
