"""The Foxglove layout shipped as docs/foxglove-layout.json, built with the
foxglove-sdk's own layout types (`foxglove.layouts`): a 3D panel in the field
frame (the world, particles, estimate, truth, observation rays, scans), the
camera image, plots of error, confidence and cycle time, and a log panel.
It suits both an exported MCAP and `legged-mcl bridge foxglove`.

    python -m tools.foxglove.layout > docs/foxglove-layout.json
"""

import json


def layout():
    """The layout as a JSON-ready dict (foxglove.layouts' own serialization)."""
    import foxglove.layouts as fl

    three_d = fl.ThreeDeePanel(title="field", config=fl.ThreeDeeConfig(
        follow_tf="field", fixed_frame="field", follow_mode="follow-none",
        topics={
            "/foxglove/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            "/foxglove/observations": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            "/foxglove/particles": fl.BaseRendererPosesTopicSettings(visible=True, type="arrow",
                                                                     arrow_scale=(0.12, 0.02, 0.02),
                                                                     gradient=("#3a6fd8", "#3a6fd8")),
            "/foxglove/estimate": fl.BaseRendererPoseTopicSettings(visible=True, type="arrow",
                                                                   arrow_scale=(0.35, 0.06, 0.06), color="#d8412f"),
            "/foxglove/truth": fl.BaseRendererPoseTopicSettings(visible=True, type="arrow",
                                                                arrow_scale=(0.35, 0.06, 0.06), color="#1d9a3a"),
            "/foxglove/scan": fl.BaseRendererLaserScanTopicSettings(visible=True, color_mode="flat",
                                                                    flat_color="#555555"),
        }))
    image = fl.ImagePanel(title="camera", config=fl.ImageConfig(image_mode=fl.ImageModeConfig(
        image_topic="/foxglove/camera")))

    def plot(title, *paths):
        return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=[fl.PlotSeries(value=p) for p in paths],
                                                              show_legend=True))

    plots = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=plot("position error (m)", "/estimate.error")),
        fl.SplitItem(content=plot("confidence", "/estimate.confidence")),
        fl.SplitItem(content=plot("cycle time, median (ms)", "/stats.stats.total_ms_median",
                                  "/stats.stats.filter_ms_median", "/stats.stats.vision_ms_median")),
    ])
    log = fl.LogPanel(title="log", config=fl.LogConfig(topic_to_render="/foxglove/log"))
    right = fl.SplitContainer(direction="column", items=[fl.SplitItem(proportion=2, content=image),
                                                         fl.SplitItem(proportion=3, content=plots),
                                                         fl.SplitItem(proportion=1, content=log)])
    root = fl.Layout(content=fl.SplitContainer(direction="row", items=[fl.SplitItem(proportion=3, content=three_d),
                                                                       fl.SplitItem(proportion=2, content=right)]))
    return json.loads(root.to_json())


if __name__ == "__main__":
    print(json.dumps(layout(), indent=2))
