"""A Foxglove layout for a cell's recording or live service, with foxglove-sdk's own
layout classes: the 3D scene beside a camera's AR overlay and the plots of the override,
the separation and S_p."""

from __future__ import annotations

from collections.abc import Sequence

import foxglove.layouts as fl

from bus.keys import stream_key

__all__ = ["cell_layout"]


def cell_layout(
    cell_id: str, cameras: Sequence[str] = (), depth_cameras: Sequence[str] = ()
) -> str:
    """The layout's JSON (Foxglove: Layout -> Import from file).

    Args:
        cell_id: The cell (the topics are its keys).
        cameras: Cameras whose AR overlay (``camera/<name>/overlay_jpeg``) it shows, the
            first beside the scene.
        depth_cameras: Cameras whose point clouds (``camera/<name>/points``) the 3D
            panel shows, coloured by height.
    """

    def key(stream: str) -> str:
        return stream_key(cell_id, stream)

    visible = fl.BaseRendererSceneUpdateTopicSettings(visible=True)
    cloud = fl.BaseRendererPointCloudTopicSettings(
        visible=True, point_size=3.0, color_mode="colormap", color_field="z", color_map="turbo"
    )
    three_d = fl.ThreeDeePanel(
        title="cell (base frame)",
        config=fl.ThreeDeeConfig(
            follow_tf="base",
            topics={
                key("scene/entities"): visible,
                key("scene/truth"): visible,
                **{key(f"camera/{name}/points"): cloud for name in depth_cameras},
            },
        ),
    )
    override = key("safety/speed_override")
    plots = fl.PlotPanel(
        title="speed and separation",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=f"{override}.scale", label="override", enabled=True),
                fl.PlotSeries(value=f"{override}.separation_m", label="separation m", enabled=True),
                fl.PlotSeries(
                    value=f"{override}.protective_distance_m", label="S_p m", enabled=True
                ),
            ],
            show_legend=True,
        ),
    )
    right: list[fl.SplitItem] = [
        fl.SplitItem(
            proportion=1,
            content=fl.ImagePanel(
                title=f"{name} (AR overlay)",
                config=fl.ImageConfig(
                    image_mode=fl.ImageModeConfig(image_topic=key(f"camera/{name}/overlay_jpeg"))
                ),
            ),
        )
        for name in cameras[:1]
    ]
    right.append(fl.SplitItem(proportion=1, content=plots))
    layout = fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=2, content=three_d),
                fl.SplitItem(
                    proportion=1, content=fl.SplitContainer(direction="column", items=right)
                ),
            ],
        )
    )
    return str(layout.to_json())
