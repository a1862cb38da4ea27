"""The viewer's relighting panel without a browser: lights, views, and the primary-image cache."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from fluonerf_ns.lights.names import COEFFS_KEY
from fluonerf_ns.lights.compose import compose
from fluonerf_ns.spectra.lights import display_light
from fluonerf_ns.viewer.controls import CPU_MAX_RES, DISPLAY_OPTIONS, LABEL_DISPLAY
from fluonerf_ns.viewer.panel import RelightingPanel
from fluonerf_ns.viewer.cache import camera_key
from fluonerf_ns.viewer.relight import (
    FAMILY_SOURCES,
    SOURCE_BLACKBODY,
    SOURCE_LED,
    SOURCE_MANUAL,
    SOURCE_WHITE,
    LightChoice,
    Relighter,
    compose_views,
    weight_slider_max,
)
from fluonerf_ns.viewer.views import VIEW_FLUORESCENCE, VIEW_RGB, VIEW_WHITE, VIEW_WHITE_BALANCED
from tests.test_model import make_pipeline
from tests.tiny_dataset import write_tiny_dataset

PRIMARIES = ["C", "M", "Y"]


def identity(x, coeffs=None):
    return x


@pytest.fixture(scope="module")
def display_relighter():
    spectra = np.stack([display_light(p) for p in PRIMARIES])
    return Relighter(PRIMARIES, spectra, None, [1 / 3] * 3, relight={"warm": [0.1, 0.5, 0.9]})


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    return make_pipeline(write_tiny_dataset(tmp_path_factory.mktemp("scene")))


def viewer_camera(pipeline, index=0):
    """A camera like the viewer's: no light metadata."""
    camera = copy.deepcopy(pipeline.datamanager.train_dataset.cameras[index : index + 1])
    camera.metadata = {}
    return camera


def reflector_rgb(relighter, coeffs):
    return np.asarray(coeffs) @ relighter.white_reflector


def test_led_peak_moves_the_fitted_light_from_blue_to_red(display_relighter):
    blue = display_relighter.light(LightChoice(source=SOURCE_LED, led_peak_nm=450.0))
    red = display_relighter.light(LightChoice(source=SOURCE_LED, led_peak_nm=630.0))
    rgb_blue, rgb_red = reflector_rgb(display_relighter, blue.coeffs), reflector_rgb(display_relighter, red.coeffs)
    assert rgb_red[0] / rgb_red[2] > 1.5 * rgb_blue[0] / rgb_blue[2]
    assert blue.fit is not None and blue.target is not None and blue.target.shape == (49,)
    # a narrow LED is far outside the span of broad display primaries: the panel says so
    assert blue.notes and "outside the span" in blue.notes[0]


def test_same_power_scales_every_light_to_the_white_lights_power(display_relighter):
    white_power = display_relighter.white_power
    for choice in [
        LightChoice(source=SOURCE_LED, led_peak_nm=520.0, led_half_width_nm=30.0),
        LightChoice(source=SOURCE_BLACKBODY, blackbody_temperature_K=2700.0),
        LightChoice(source="CIE D65"),
        LightChoice(source="Primary M alone"),
        LightChoice(source="Data set: warm"),
    ]:
        light = display_relighter.light(choice)
        assert light.coeffs @ display_relighter.primary_power == pytest.approx(white_power, rel=1e-9), choice
        doubled = display_relighter.light(LightChoice(**{**choice.__dict__, "intensity": 2.0}))
        np.testing.assert_allclose(doubled.coeffs, 2 * light.coeffs, rtol=1e-9)
    raw = display_relighter.light(LightChoice(source="Primary M alone", same_power=False))
    np.testing.assert_allclose(raw.coeffs, [0, 1, 0])
    np.testing.assert_allclose(display_relighter.light(LightChoice()).coeffs, [1 / 3] * 3)


def test_hand_set_weights_are_the_light(display_relighter):
    light = display_relighter.light(LightChoice(source=SOURCE_MANUAL, manual_weights=(0.2, 0.0, 1.5), intensity=3.0))
    np.testing.assert_allclose(light.coeffs, [0.2, 0.0, 1.5])
    assert light.fit is None and light.target is None


def test_presets_cover_illuminants_leds_relight_lights_and_each_primary(display_relighter):
    options = display_relighter.source_options()
    # white, one source per light family (lights/families.py), hand-set weights, then the presets
    assert options[: len(FAMILY_SOURCES) + 2] == [SOURCE_WHITE, *FAMILY_SOURCES, SOURCE_MANUAL]
    assert options[1:3] == [SOURCE_LED, SOURCE_BLACKBODY]
    for expected in ["CIE D65", "CIE A", "CIE FL2", "CIE LED-B3", "LED 405 nm", "Data set: warm", "Primary C alone"]:
        assert expected in options
    assert weight_slider_max(display_relighter) >= 4 * display_relighter.light(LightChoice(source="Primary Y alone")).coeffs.max() - 1e-9


def test_fluorescence_view_is_zero_for_a_white_reflector_and_not_for_a_fluorescent_surface(display_relighter):
    relighter = display_relighter
    reflector = torch.tensor(relighter.white_reflector, dtype=torch.float64)  # [C, 3]
    spectra = relighter.spectra
    blue_excitation = spectra[:, :20].sum(axis=1) / spectra.sum(axis=1)  # fraction of power below 500 nm
    emission = torch.tensor([0.8, 0.3, 0.05], dtype=torch.float64)  # orange, whatever the light
    grey = 0.5 * reflector / float(reflector.sum(0).max())
    fluorescent = torch.tensor(blue_excitation)[:, None] * emission[None]
    stack = torch.stack([grey, fluorescent])  # [2 pixels, C, 3]

    white = relighter.views(stack, relighter.white, identity)
    torch.testing.assert_close(white[VIEW_FLUORESCENCE], torch.zeros_like(white[VIEW_FLUORESCENCE]))
    torch.testing.assert_close(white[VIEW_WHITE_BALANCED], white[VIEW_WHITE])

    # primary Y (display red + green) does not excite the blue-absorbing dye: the surface goes dark
    # while the white balance of the white-light image predicts it bright
    yellow = relighter.light(LightChoice(source="Primary Y alone"))
    views = relighter.views(stack, yellow.coeffs, identity)
    assert float(views[VIEW_FLUORESCENCE][0].abs().max()) < 1e-9  # the reflector follows the white balance
    assert float(views[VIEW_FLUORESCENCE][1].max()) > 0.3 * float(views[VIEW_WHITE_BALANCED][1].max())
    relit = torch.einsum("c,pcd->pd", torch.tensor(yellow.coeffs), stack)
    torch.testing.assert_close(views[VIEW_RGB], relit)


def test_models_without_primary_spectra_get_weights_and_coefficient_presets_only():
    relighter = Relighter(PRIMARIES, None, None, [1.0, 1.0, 1.0], relight={"dim": [0.1, 0.1, 0.1]})
    options = relighter.source_options()
    assert SOURCE_LED not in options and SOURCE_BLACKBODY not in options
    assert not any(o.startswith("CIE") or o.startswith("LED ") for o in options)
    assert {"Primary C alone", "Data set: dim", SOURCE_MANUAL, SOURCE_WHITE} <= set(options)
    with pytest.raises(ValueError, match="primary spectra"):
        relighter.light(LightChoice(source=SOURCE_LED))
    np.testing.assert_allclose(relighter.light(LightChoice(source="Primary Y alone")).coeffs, [0, 0, 3.0])
    # grey world: a view whose primaries are grey under each primary shows no fluorescence
    stack = torch.rand(5, 4, 1, 1).expand(5, 4, 3, 3).contiguous()
    views = relighter.views(stack, [0.0, 2.0, 1.0], identity)
    torch.testing.assert_close(views[VIEW_FLUORESCENCE], torch.zeros(5, 4, 3), atol=1e-6, rtol=0)


def test_a_light_change_recomposes_the_cached_primaries_without_querying_the_field(pipeline, monkeypatch):
    model = pipeline.model.eval()
    panel = model.relighting_panel
    assert isinstance(panel, RelightingPanel)
    camera = viewer_camera(pipeline)
    assert not panel.takes(camera)  # no viewer: the model renders as before
    panel.attach(model)
    assert panel.takes(camera)
    field_calls = []
    original = model.field_outputs_for_camera

    def counting(*args, **kwargs):
        field_calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(model, "field_outputs_for_camera", counting)
    first = model.get_outputs_for_camera(camera)
    assert len(field_calls) == 1 and panel.last_frame["kind"] == "full render"
    assert list(first)[:4] == [VIEW_RGB, VIEW_FLUORESCENCE, VIEW_WHITE, VIEW_WHITE_BALANCED]
    assert {"primary_C", "primary_M", "primary_Y", "depth", "accumulation", "rgb_linear"} <= set(first)

    light = panel.set_choice(source=SOURCE_LED, led_peak_nm=620.0)
    relit = model.get_outputs_for_camera(camera)
    assert len(field_calls) == 1 and panel.last_frame["kind"] == "recomposed"
    torch.testing.assert_close(relit["depth"], first["depth"])
    # what the panel shows is the model's superposition under the light's coefficients
    with_light = copy.deepcopy(camera)
    with_light.metadata = {COEFFS_KEY: torch.tensor(np.asarray(light.coeffs)[None], dtype=torch.float32)}
    reference = model.get_outputs_for_camera(with_light)  # a camera with a light bypasses the panel
    assert len(field_calls) == 2
    torch.testing.assert_close(relit["rgb_linear"], reference["rgb_linear"].clamp(0, 1), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(relit["rgb"], reference["rgb"], rtol=1e-5, atol=1e-6)
    stack = model.render_primary_images(camera)  # [C, H, W, 3]
    assert len(field_calls) == 3
    expected = compose(stack.permute(1, 2, 0, 3), torch.tensor(light.coeffs, dtype=torch.float32))
    torch.testing.assert_close(relit["rgb_linear"], expected.clamp(0, 1), rtol=1e-5, atol=1e-6)

    # another view, or new weights, is a new field evaluation
    model.get_outputs_for_camera(viewer_camera(pipeline, 1))
    assert len(field_calls) == 4
    with torch.no_grad():
        next(model.field.parameters()).add_(0.0)
    model.get_outputs_for_camera(camera)
    assert len(field_calls) == 5
    model.relighting_panel = RelightingPanel()  # leave the shared pipeline as it was


def test_camera_key_sees_pose_intrinsics_and_size(pipeline):
    camera = viewer_camera(pipeline)
    key = camera_key(camera)
    moved = copy.deepcopy(camera)
    moved.camera_to_worlds[..., 0, 3] += 1e-4
    zoomed = copy.deepcopy(camera)
    zoomed.fx[...] *= 1.01
    resized = copy.deepcopy(camera)
    resized.rescale_output_resolution(2.0)
    assert len({key, camera_key(moved), camera_key(zoomed), camera_key(resized)}) == 4
    assert camera_key(copy.deepcopy(camera)) == key


def test_views_are_computed_only_when_read(display_relighter):
    encoded = []

    def encode(x, coeffs=None):
        encoded.append(x.shape)
        return x

    stack = torch.rand(6, 5, 3, 3)
    relight = {"rgb_warm": torch.tensor([0.1, 0.5, 0.9])}
    outputs = compose_views(display_relighter, stack, [0.2, 0.3, 0.4], encode, ["primary_C", "primary_M", "primary_Y"], relight)
    assert list(outputs) == [
        VIEW_RGB, VIEW_FLUORESCENCE, VIEW_WHITE, VIEW_WHITE_BALANCED, "primary_C", "primary_M", "primary_Y", "rgb_warm", "rgb_linear"
    ]
    assert "rgb" in outputs and not encoded  # listing the outputs computes nothing
    first = outputs[VIEW_RGB]
    assert outputs[VIEW_RGB] is first and len(encoded) == 1
    torch.testing.assert_close(first, torch.einsum("c,hwcd->hwd", torch.tensor([0.2, 0.3, 0.4]), stack))
    torch.testing.assert_close(outputs["rgb_warm"], torch.einsum("c,hwcd->hwd", relight["rgb_warm"], stack))
    everything = dict(outputs.items())
    assert len(encoded) == 8 and all(isinstance(v, torch.Tensor) for v in everything.values())


def test_models_with_a_live_panel_still_copy_and_pickle(pipeline):
    import pickle

    panel = RelightingPanel()
    panel.attach(pipeline.model)
    for copied in (copy.deepcopy(panel), pickle.loads(pickle.dumps(panel))):
        assert isinstance(copied, RelightingPanel) and not copied.live and len(copied.cache) == 0


class FakeViewer:
    """What the panel uses of nerfstudio's viewer, around a real viser server (no browser)."""

    def __init__(self, pipeline):
        import viser

        from tests.helpers.browser import free_port

        self.pipeline = pipeline
        self.viser_server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
        self.render_statemachines = {}

        class Setting:
            value = 512  # nerfstudio's default "Max res"

        class Controls:
            output_render, split, split_output_render = "rgb", False, "rgb"
            _max_res = Setting()

            @property
            def max_res(self):
                return self._max_res.value

        self.control_panel = Controls()

    def get_model(self):
        return self.pipeline.model

    def set_up_panels(self):
        """As nerfstudio's viewer does: every ViewerControl found in the pipeline gets ``_setup``."""
        from nerfstudio.viewer.utils import parse_object
        from nerfstudio.viewer.viewer_elements import ViewerControl

        controls = [c for _, c in parse_object(self.pipeline, ViewerControl, "Custom Elements")]
        for control in controls:
            control._setup(self)
        return controls


def gui_labels(server) -> list:
    """Labels of the GUI inputs a viser server holds."""
    return [h._impl.label for h in server.gui._gui_input_handle_from_id.values()]


@pytest.fixture
def fake_viewer():
    viewers = []

    def make(pipeline):
        viewers.append(FakeViewer(pipeline))
        return viewers[-1]

    yield make
    for viewer in viewers:
        viewer.viser_server.stop()


def test_the_viewer_sets_up_one_panel_with_spectral_controls(pipeline, fake_viewer):
    viewer = fake_viewer(pipeline)
    controls = viewer.set_up_panels()
    panel = pipeline.model.relighting_panel
    try:
        assert panel in controls and panel.live
        labels = gui_labels(viewer.viser_server)
        for label in ["Light", "LED peak (nm)", "LED half width (nm)", "Colour temperature (K)", "Intensity",
                      "Same power as white", "Weight C", "Weight M", "Weight Y"]:
            assert labels.count(label) == 1, label
        assert "plot" in panel._handles and "note" not in panel._handles
        assert viewer.control_panel.max_res == CPU_MAX_RES  # the model is on CPU
        assert labels.count(LABEL_DISPLAY) == 1 and panel._handles["display"].value == next(iter(DISPLAY_OPTIONS))
        # White is chosen: the LED and blackbody sliders would show another light's state, so they are hidden
        assert not panel._handles["led_peak_nm"].visible and not panel._handles["blackbody_temperature_K"].visible
        # the evaluation frame's light (the tiny data set's val frame is lit by M) is a preset
        assert "Test light: M" in panel._handles["source"].options
        np.testing.assert_allclose(panel.relighter.presets["Test light: M"].coeffs, [0, 1, 0])
        panel.select(source=SOURCE_LED, led_peak_nm=600.0)
        assert panel._handles["source"].value == SOURCE_LED and panel._handles["led_peak_nm"].value == 600.0
        assert panel._handles["led_peak_nm"].visible and panel._handles["led_half_width_nm"].visible and not panel._handles["blackbody_temperature_K"].visible
        # the sliders show the fit's signed weights (a 600 nm LED on C, M, Y takes a negative share of one)
        assert panel.coeffs().min() < 0
        np.testing.assert_allclose([h.value for h in panel._weights], panel.coeffs(), atol=1e-9)
        outputs = pipeline.model.get_outputs_for_camera(viewer_camera(pipeline))
        assert panel.last_frame["kind"] == "full render" and "fluorescence" in outputs
    finally:
        pipeline.model.relighting_panel = RelightingPanel()


class TypedValue:
    """What a viser callback receives when a person types into a control's number box."""

    def __init__(self, handle, value):
        self.client, self.target = "a browser", type("Target", (), {"value": value})()


def test_typed_values_outside_a_sliders_range_never_reach_the_fit(pipeline, fake_viewer, monkeypatch):
    viewer = fake_viewer(pipeline)
    viewer.set_up_panels()
    panel = pipeline.model.relighting_panel
    try:
        fitted = []
        original = panel.relighter.light
        monkeypatch.setattr(panel.relighter, "light", lambda choice: fitted.append(choice.copy()) or original(choice))
        panel.select(source=SOURCE_BLACKBODY, blackbody_temperature_K=6500.0)
        # typing 3000 sends 3, 30, 300 and 3000 K; the slider's range is 1500-10000 K
        for typed in (3.0, 30.0, 300.0, 3000.0):
            panel._on_light_slider("blackbody_temperature_K", TypedValue(panel._handles["blackbody_temperature_K"], typed))
        temperatures = [choice.blackbody_temperature_K for choice in fitted]
        assert temperatures == [6500.0, 3000.0], temperatures
        assert panel.light.label == "blackbody 3000 K" and len(panel.ignored_inputs) == 3
        assert panel.ignored_inputs[0] == "colour temperature 3 K is outside 1500–10000 K"
        for field, typed in (("led_peak_nm", 4.0), ("led_half_width_nm", 0.5), ("led_peak_nm", float("nan"))):
            panel._on_light_slider(field, TypedValue(panel._handles[field], typed))
        panel._on_intensity(TypedValue(panel._handles["intensity"], 40.0))
        panel._on_weight(0, TypedValue(panel._weights[0], -2.0 * panel._weight_max))
        assert len(fitted) == 2 and panel.light.label == "blackbody 3000 K" and len(panel.ignored_inputs) == 8
        # the relighter refuses such a light whatever calls it
        with pytest.raises(ValueError, match="colour temperature 5 K is outside 1500–10000 K"):
            original(LightChoice(source=SOURCE_BLACKBODY, blackbody_temperature_K=5.0))
    finally:
        pipeline.model.relighting_panel = RelightingPanel()


def test_models_made_of_fluonerf_members_get_one_panel(tmp_path, fake_viewer):
    from fluonerf_ns.method_configs.baseline_configs import rgbnerf_cpu_config

    pipeline = make_pipeline(write_tiny_dataset(tmp_path / "scene", num_frames=7), rgbnerf_cpu_config)
    viewer = fake_viewer(pipeline)
    viewer.set_up_panels()
    # the members' own panels never set up, even when called (nerfstudio does not reach them
    # through the ModuleList today)
    for member in pipeline.model.members:
        member.relighting_panel._setup(viewer)
        assert not member.relighting_panel.live
    assert pipeline.model.relighting_panel.live
    assert gui_labels(viewer.viser_server).count("Light") == 1
    model = pipeline.model.eval()
    camera = viewer_camera(pipeline)
    light = model.relighting_panel.set_choice(source="Primary M alone")
    relit = model.get_outputs_for_camera(camera)
    stack = model.render_primary_images(camera)
    expected = compose(stack.permute(1, 2, 0, 3), torch.tensor(light.coeffs, dtype=torch.float32))
    torch.testing.assert_close(relit["rgb_linear"], expected.clamp(0, 1), rtol=1e-5, atol=1e-6)


def test_a_model_without_primary_spectra_gets_weights_and_a_note(tmp_path, fake_viewer):
    def without_spectra(meta):
        meta.pop("primary_spectra")
        meta["frames"][-1]["light"] = [1.0, 1.0, 1.0]

    pipeline = make_pipeline(write_tiny_dataset(tmp_path / "scene", edit=without_spectra))
    assert pipeline.model.primary_spectra is None
    viewer = fake_viewer(pipeline)
    viewer.set_up_panels()
    panel = pipeline.model.relighting_panel
    labels = gui_labels(viewer.viser_server)
    assert "LED peak (nm)" not in labels and "Colour temperature (K)" not in labels
    assert {"Light", "Weight C", "Weight M", "Weight Y", "Intensity"} <= set(labels)
    assert "note" in panel._handles and "plot" not in panel._handles
    assert SOURCE_LED not in panel._handles["source"].options
    outputs = pipeline.model.get_outputs_for_camera(viewer_camera(pipeline))
    assert outputs["fluorescence"].shape == outputs["rgb"].shape


def test_structured_heads_give_a_physical_fluorescence_view(tmp_path):
    """With learned dyes the fluorescence view is the model's fluorescent term under the panel's light."""
    pipe = make_pipeline(write_tiny_dataset(tmp_path / "scene"), head_type="structured", num_dyes=2)
    model = pipe.model.eval()
    panel = model.relighting_panel
    panel.attach(model)
    camera = viewer_camera(pipe)
    light = panel.set_choice(source=SOURCE_LED, led_peak_nm=450.0)
    shown = model.get_outputs_for_camera(camera)
    recomposed = model.get_outputs_for_camera(camera)  # a second frame comes from the cache
    assert panel.last_frame["kind"] == "recomposed"
    with_light = copy.deepcopy(camera)
    with_light.metadata = {COEFFS_KEY: torch.tensor(np.asarray(light.coeffs)[None], dtype=torch.float32)}
    reference = model.get_outputs_for_camera(with_light)  # the model's own render under those coefficients
    torch.testing.assert_close(shown[VIEW_FLUORESCENCE], reference["fluorescence"], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(recomposed[VIEW_FLUORESCENCE], reference["fluorescence"], rtol=1e-5, atol=1e-6)
    # another light changes it: it is recomposed, not a cached extra
    panel.set_choice(source=SOURCE_LED, led_peak_nm=620.0)
    assert not torch.allclose(model.get_outputs_for_camera(camera)[VIEW_FLUORESCENCE], shown[VIEW_FLUORESCENCE])
    assert "fluorescent_primary_linear" not in shown and "dye_amounts" in shown


def test_every_frame_is_composed_under_exactly_one_light_while_another_thread_changes_it(pipeline):
    """The render loop's frames and the pushed frames read the light once (coefficients and version
    together): one thread changes the light many times while two others compose frames, and every
    frame equals the cached primaries composed under one of the lights."""
    import threading

    from fluonerf_ns.viewer.push import ShownView

    model = pipeline.model.eval()
    panel = model.relighting_panel
    panel.attach(model)
    try:
        camera = viewer_camera(pipeline)
        model.get_outputs_for_camera(camera)  # cache the view
        entry = next(iter(panel.cache._entries.values()))
        peaks = np.linspace(420.0, 660.0, 9)
        lights = [panel.relighter.light(LightChoice(source=SOURCE_LED, led_peak_nm=float(p))).coeffs for p in peaks]
        expected = torch.stack([compose(entry.stack, torch.tensor(c, dtype=torch.float32)).clamp(0, 1) for c in lights])
        stop, frames, errors = threading.Event(), [], []

        def change_light():
            for round_ in range(40):
                for peak in peaks:
                    panel.set_choice(source=SOURCE_LED, led_peak_nm=float(peak))
            stop.set()

        def render(kind):
            shown = ShownView(entry, camera, {}, 0.0)
            try:
                while not stop.is_set():
                    if kind == "render loop":
                        frames.append(model.get_outputs_for_camera(camera)["rgb_linear"])
                    else:
                        frames.append(panel._compose_shown(shown)[0]["rgb_linear"])
            except Exception as error:  # reported in the main thread
                errors.append(error)

        panel.set_choice(source=SOURCE_LED, led_peak_nm=float(peaks[0]))
        threads = [threading.Thread(target=render, args=(k,)) for k in ("render loop", "pushed")]
        for thread in threads:
            thread.start()
        change_light()
        for thread in threads:
            thread.join(60)
        assert not errors, errors
        assert len(frames) >= 20, len(frames)
        distinct = set()
        for frame in frames:
            distance = (expected - frame[None]).abs().flatten(1).max(dim=1).values
            assert float(distance.min()) < 1e-6, f"a frame under no single light (nearest {float(distance.min()):.3g})"
            distinct.add(int(distance.argmin()))
        assert len(distinct) >= 3, distinct  # the light did change under the renders
    finally:
        model.relighting_panel = RelightingPanel()
