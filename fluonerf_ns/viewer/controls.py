"""The relighting panel's controls in nerfstudio's web viewer: what the page shows and what it sends.

``PanelControls`` is mixed into ``RelightingPanel`` (``fluonerf_ns.viewer.panel``): it builds the
"Relighting" folder (light dropdown, the light families' sliders, intensity, "Same power as white",
one signed weight slider per primary, the spectrum plot, the status), turns the page's events into
light changes, and makes the controls, the status and the plot follow the light once it has settled
(``GUI_SYNC_DELAY_S``, ``PLOT_DELAY_S``), so that the relit frame reaches the page first.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Callable

import numpy as np

from fluonerf_ns.spectra.display_transform import DisplayTransformConfig
from fluonerf_ns.spectra.grid import WAVELENGTHS_NM
from fluonerf_ns.lights.families import Parameter
from fluonerf_ns.viewer.relight import (
    FAMILY_SLIDERS,
    FAMILY_SOURCES,
    INTENSITY_RANGE,
    SOURCE_MANUAL,
    family_source,
    out_of_range,
    slider_key,
    slider_step,
    weight_slider_max,
)



def slider_label(parameter: Parameter) -> str:
    """A family slider's label: ``LED peak (nm)``."""
    label = parameter.label[:1].upper() + parameter.label[1:]
    return f"{label} ({parameter.unit})" if parameter.unit else label


FOLDER_LABEL = "Relighting"
LABEL_SOURCE = "Light"
LABEL_PEAK = slider_label(FAMILY_SLIDERS["led_peak_nm"][1])
LABEL_WIDTH = slider_label(FAMILY_SLIDERS["led_half_width_nm"][1])
LABEL_TEMPERATURE = slider_label(FAMILY_SLIDERS["blackbody_temperature_K"][1])
LABEL_INTENSITY = "Intensity"
LABEL_SAME_POWER = "Same power as white"
LABEL_DISPLAY = "Colours"

#: the "Colours" dropdown: how the views turn camera RGB into display colours
DISPLAY_OPTIONS = {
    "sRGB, white balance of the viewing light": DisplayTransformConfig("srgb", "viewing"),
    "sRGB, white balance of each light": DisplayTransformConfig("srgb", "light"),
    "Camera RGB (the metrics' space)": DisplayTransformConfig("camera", "viewing"),
}
#: nerfstudio's "Max res" on CPU: a full render of the default fluonerf-cpu model runs at roughly
#: 3–6 k rays/s on 2 loaded cores, so 128 px (128×96, 12 k rays) is a first frame in 2–4 s where
#: the viewer's 512 took a minute (docs/viewer.md)
CPU_MAX_RES = 128
#: seconds without a light change before the plot is redrawn (0: at once)
PLOT_DELAY_S = 0.3
#: seconds without a light change before the controls and the status follow the light (0: at once):
#: their messages would queue beside the relit frame, and the page would redraw the panel before it
#: shows the frame; the longest they wait while the light keeps changing
GUI_SYNC_DELAY_S = 0.25
GUI_SYNC_MAX_WAIT_S = 0.5
#: the sliders each light source owns (the others are hidden: they would show another light's state)
SOURCE_SLIDERS = {source: tuple(slider_key(entry, p) for p in entry.parameters) for source, entry in FAMILY_SOURCES.items()}


def weight_label(primary: str) -> str:
    return f"Weight {primary}"


VIEWS_HELP = (
    "**Views** (Control tab, *Output type*): `rgb` the relit view; `fluorescence` the model's own "
    "fluorescent term under the light for structured heads with dyes (`--pipeline.model.head-type "
    "structured`), otherwise a heuristic, not a physical fluorescence term: |relit − WB(white)|, where the relit view departs from a "
    "white balance of the white-light view (`white_light`, balanced: `white_balanced`). "
    "Fluorescent surfaces light up, but so do strongly coloured reflectors (e.g. an orange box "
    "under a warm light); `primary_<name>` one primary alone. **Colours**: sRGB through the "
    "camera's colour matrix (white balance of the viewing light: relit lights keep their colour), "
    "or the data set's camera RGB, where the metrics are computed."
)
NO_SPECTRA_NOTE = (
    "*This model's data set has no primary spectra: spectral lights (LED, blackbody, illuminants) "
    "cannot be fitted. Set the primary weights by hand or pick a coefficient preset; the "
    "fluorescence view uses a grey-world white.*"
)


def short_note(note: str, label: str) -> str:
    """A fit warning without the light's name and the numbers the status already shows."""
    if note.startswith(f"{label}: "):
        note = note[len(label) + 2 :]
    return note.split(" (predicted response error")[0]


class PanelControls:
    """The GUI half of ``RelightingPanel`` (module docstring); the panel holds the state it reads."""

    def _build_gui(self) -> None:
        assert self.relighter is not None and self.viewer is not None
        relighter = self.relighter
        gui = self.viser_server.gui
        stats = getattr(self.viewer, "stats_markdown", None)
        order = stats.order + 0.5 if stats is not None else None  # just above the viewer's tabs
        handles = self._handles
        with gui.add_folder(FOLDER_LABEL, order=order):
            handles["status"] = gui.add_markdown("")
            handles["source"] = gui.add_dropdown(
                LABEL_SOURCE, relighter.source_options(), initial_value=self.choice.source, hint="The light to relight the view with"
            )
            if self.display is not None and self.display.mode == "srgb":
                current = next((k for k, v in DISPLAY_OPTIONS.items() if v == self.display.config), None)
                options = list(DISPLAY_OPTIONS) if current else [self.display.describe(), *DISPLAY_OPTIONS]
                handles["display"] = gui.add_dropdown(
                    LABEL_DISPLAY, options, initial_value=current or options[0],
                    hint="How camera RGB becomes display colours (metrics always use camera RGB)",
                )
            if relighter.spectral:  # a slider per parameter of each light family (lights/families.py)
                for key, (_, parameter) in FAMILY_SLIDERS.items():
                    handles[key] = gui.add_slider(
                        slider_label(parameter), *parameter.range, parameter.step, self.choice.values[key], hint=parameter.hint
                    )
            handles["intensity"] = gui.add_slider(
                LABEL_INTENSITY, *INTENSITY_RANGE, 0.05, self.choice.intensity, hint="Factor on the light's power"
            )
            handles["same_power"] = gui.add_checkbox(
                LABEL_SAME_POWER, self.choice.same_power,
                hint="Scale each light's fit to the radiant power of the white (viewing) light",
            )
            top = self._weight_max = weight_slider_max(relighter)
            step = slider_step(top)
            self._weights = [
                gui.add_slider(
                    # signed: the fit may give a primary a negative share (the composed light stays >= 0)
                    weight_label(name), -top, top, step, float(np.clip(relighter.white[i], -top, top)),
                    hint=f"Coefficient of primary {name} (moving it sets the weights by hand)",
                )
                for i, name in enumerate(relighter.primary_names)
            ]
            if relighter.spectral:
                handles["plot"] = gui.add_plotly(self._figure(), aspect=1.35)
            else:
                handles["note"] = gui.add_markdown(NO_SPECTRA_NOTE)
            handles["help"] = gui.add_markdown(VIEWS_HELP)

        handles["source"].on_update(self._on_source)
        if "display" in handles:
            handles["display"].on_update(self._on_display)
        for name in FAMILY_SLIDERS:
            if name in handles:
                handles[name].on_update(lambda event, name=name: self._on_light_slider(name, event))
        handles["intensity"].on_update(self._on_intensity)
        handles["same_power"].on_update(self._on_same_power)
        for index, handle in enumerate(self._weights):
            handle.on_update(lambda event, index=index: self._on_weight(index, event))

    # ----------------------------------------------------------------------------------------
    # GUI callbacks (viser's thread pool). Updates the server makes itself come with no client
    # and are ignored, so that the sliders can follow the light.

    def _on_source(self, event) -> None:
        if event.client is None:
            return
        with self._lock:
            self.choice.source = event.target.value
            if self.choice.source == SOURCE_MANUAL:
                self.choice.manual_weights = tuple(float(h.value) for h in self._weights)
        self._changed()

    def _on_display(self, event) -> None:
        if event.client is None or self.display is None:
            return
        config = DISPLAY_OPTIONS.get(event.target.value)
        if config is not None:
            with self._lock:
                self.display = self.display.with_config(config)
                self.light_version += 1  # the same light, other display colours: every view is recomposed
            self._show_light()

    def _rejected(self, field: str, value: float) -> bool:
        """Whether a control's value lies outside its range (a number box sends every keystroke:
        "5" on the way to "5000"); such values are noted and never applied."""
        problem = out_of_range(field, value)
        if problem:
            self.ignored_inputs.append(problem)
            self._update_status(f"ignored: {problem}")
        return problem is not None

    def _on_light_slider(self, name: str, event) -> None:
        if event.client is None:
            return
        value = float(event.target.value)
        if self._rejected(name, value):
            return
        with self._lock:  # a family's slider selects the family's light
            self.choice.values[name], self.choice.source = value, family_source(FAMILY_SLIDERS[name][0])
        self._changed()

    def _on_intensity(self, event) -> None:
        if event.client is None or self._rejected("intensity", float(event.target.value)):
            return
        with self._lock:
            previous, self.choice.intensity = self.choice.intensity, float(event.target.value)
            if self.choice.source == SOURCE_MANUAL and previous > 0:
                # hand-set weights are the light: intensity scales them
                ratio = self.choice.intensity / previous
                self.choice.manual_weights = tuple(w * ratio for w in self.choice.manual_weights)
        self._changed()

    def _on_same_power(self, event) -> None:
        if event.client is None:
            return
        with self._lock:
            self.choice.same_power = bool(event.target.value)
        self._changed()

    def _on_weight(self, index: int, event) -> None:
        value = float(event.target.value)
        if event.client is None:
            return
        if not (math.isfinite(value) and -self._weight_max <= value <= self._weight_max):
            self.ignored_inputs.append(f"weight {value:g} is outside ±{self._weight_max:g}")
            self._update_status(f"ignored: {self.ignored_inputs[-1]}")
            return
        with self._lock:
            weights = [float(h.value) for h in self._weights]
            weights[index] = float(event.target.value)
            self.choice.manual_weights = tuple(weights)
            self.choice.source = SOURCE_MANUAL
        self._changed()

    @staticmethod
    def _later(update: Callable[[], None]) -> None:
        """A delayed GUI update; the viewer may have closed in the meantime (viser then refuses it)."""
        try:
            update()
        except RuntimeError as error:  # "cannot schedule new futures after shutdown": the server has stopped
            if "shutdown" not in str(error):
                raise

    def _restart_timer(self, timer: str, delay_s: float, update: Callable[[], None]) -> bool:
        """Cancel the timer held in attribute ``timer``; with ``delay_s`` > 0 start it again to run
        ``update`` after ``delay_s``. Returns whether it did (if not, the caller runs ``update`` now)."""
        with self._lock:
            previous = getattr(self, timer)
            if previous is not None:
                previous.cancel()
            started = threading.Timer(delay_s, self._later, args=(update,)) if delay_s > 0 else None
            setattr(self, timer, started)
        if started is not None:
            started.daemon = True
            started.start()
        return started is not None

    def _sync_gui_soon(self) -> None:
        """``_sync_gui`` once the light has stopped changing for ``GUI_SYNC_DELAY_S`` (at the
        latest ``GUI_SYNC_MAX_WAIT_S`` after the last one), so the relit frame reaches the page first."""
        overdue = time.monotonic() - self._gui_synced >= GUI_SYNC_MAX_WAIT_S
        if not self._restart_timer("_gui_timer", 0.0 if overdue else GUI_SYNC_DELAY_S, self._sync_gui):
            self._sync_gui()

    # ----------------------------------------------------------------------------------------
    # GUI state

    def _sync_gui(self) -> None:
        """Weight sliders follow the light; the plot and the status show it."""
        if not self._handles or self.light is None:
            return
        with self._lock:
            self._gui_synced = time.monotonic()
            light, choice = self.light, self.choice.copy()
        source = choice.source
        # controls follow the choice (set here, they call back with no client: ignored)
        for name, value in (
            ("source", source),
            *choice.values.items(),
            ("intensity", choice.intensity),
            ("same_power", choice.same_power),
        ):
            handle = self._handles.get(name)
            if handle is not None and handle.value != value:
                handle.value = value
        # a slider shows the chosen light's state: those of other sources are hidden
        owned = SOURCE_SLIDERS.get(source, ())
        for name in FAMILY_SLIDERS:
            handle = self._handles.get(name)
            if handle is not None and handle.visible != (name in owned):
                handle.visible = name in owned
        if source != SOURCE_MANUAL:
            for handle, value in zip(self._weights, light.coeffs):
                clipped = float(np.clip(value, -self._weight_max, self._weight_max))
                if abs(float(handle.value) - clipped) > 1e-9:
                    handle.value = clipped
        if "plot" in self._handles:
            self._schedule_plot()
        self._update_status()

    def _schedule_plot(self) -> None:
        """Redraw the plot once the light has stopped changing for ``PLOT_DELAY_S``: building and
        sending a plotly figure, and drawing it in the page, would otherwise hold up the frame."""
        if not self._restart_timer("_plot_timer", PLOT_DELAY_S, self._update_plot):
            self._update_plot()

    def _update_plot(self) -> None:
        handle = self._handles.get("plot")
        if handle is not None:
            handle.figure = self._figure()

    def status_text(self) -> str:
        assert self.relighter is not None
        with self._lock:
            light = self.light
        lines = []
        if light is not None:
            weights = " · ".join(f"{n} {c:.4g}" for n, c in zip(self.relighter.primary_names, light.coeffs))
            lines.append(f"**{light.label}**  \nweights: {weights}")
            if light.fit is not None:
                fit = light.fit
                lines.append(
                    f"fit: residual {fit.spectral_residual:.3f}, response error "
                    f"{fit.response_error_reflective:.0%} reflective / {fit.response_error_fluorescent:.0%} fluorescent"
                )
            lines.extend(f"⚠ {short_note(note, light.label)}" for note in light.notes)
        if self.last_frame:
            frame = self.last_frame
            width, height = frame["size"]
            lines.append(
                f"frame {width}×{height}: {frame['kind']} in {frame['seconds'] * 1000:.0f} ms "
                f"({self.frames['pushed']} relit, {self.frames['recomposed']} recomposed, "
                f"{self.frames['full render']} full renders)"
            )
        return "  \n".join(lines)

    def _update_status(self, extra: str = "") -> None:
        handle = self._handles.get("status")
        if handle is not None:
            handle.content = self.status_text() + (f"  \n⚠ {extra}" if extra else "")

    def _figure(self):
        """Plotly figure: the target spectrum, its fit by the primaries and each primary's share."""
        import plotly.graph_objects as go

        assert self.relighter is not None and self.relighter.spectra is not None
        with self._lock:
            light = self.light
        assert light is not None
        relighter = self.relighter
        figure = go.Figure()
        if light.target is not None:
            figure.add_trace(
                go.Scatter(x=WAVELENGTHS_NM, y=light.target, name="target", line=dict(color="black", width=2, dash="dash"))
            )
        figure.add_trace(
            go.Scatter(
                x=WAVELENGTHS_NM, y=relighter.fitted_spectrum(light.coeffs), name="fit Σ a·P",
                line=dict(color="#1f77b4", width=3),
            )
        )
        for index, name in enumerate(relighter.primary_names):
            figure.add_trace(
                go.Scatter(
                    x=WAVELENGTHS_NM, y=light.coeffs[index] * relighter.spectra[index], name=f"{name}",
                    line=dict(width=1, dash="dot"),
                )
            )
        title = "light made by the primaries" if light.fit is None else f"fit residual {light.fit.spectral_residual:.3f}"
        figure.update_layout(
            title=dict(text=title, font=dict(size=12), x=0.5),
            margin=dict(l=35, r=10, t=30, b=30),
            xaxis=dict(title=dict(text="wavelength (nm)", font=dict(size=10)), range=[WAVELENGTHS_NM[0], WAVELENGTHS_NM[-1]]),
            yaxis=dict(rangemode="tozero"),
            legend=dict(orientation="h", y=-0.25, font=dict(size=9)),
            font=dict(size=10),
            plot_bgcolor="white",
        )
        return figure
