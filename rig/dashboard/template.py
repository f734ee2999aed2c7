"""The page's HTML: Bokeh's own, and one script that makes BokehJS restyle the page less.

BokehJS (3.9.2) writes each renderer's positioning stylesheet (a `<style>` element's text) at
every paint, whether or not it changed, and setting a style element's text makes the browser
recompute the styles of everything under it at the next read of a computed style, which BokehJS
makes several times per renderer and paint (its visual properties may be themed by CSS
variables, bokeh/bokeh#15286). A page update cost about 32 style recalculations; with the
script, which leaves a stylesheet's text alone when it would be set to what it already is, about
8 (Chromium's `RecalcStyleCount` over the updates of a live page; docs/dashboard.md). What is
drawn is the same: the stylesheets hold the same text either way.

The same script leaves a glyph renderer's positioning stylesheet alone altogether: BokehJS
places each renderer's (empty) element over its glyphs' extent in pixels at every paint, and a
line that streams moves that extent by a sub-pixel amount at every update, so its text is never
the same. Nothing is drawn in those elements (a glyph is drawn on the plot's canvas), and
without the rewrites no style recalculation is left in an update of a live page: about 10 ms of
the tab's CPU per update less (of 60 to 80 ms; a profile of the tab, docs/dashboard.md).

The script finds what it patches through `Bokeh.require`; where a Bokeh version has neither, it
does nothing, and the page works as it would without it. Each patched method keeps the original
as `.unpatched`, for the test that counts what the script saves.
"""

from __future__ import annotations

from jinja2 import Template

RESTYLE_LESS_SCRIPT = """
(() => {
  const patch = (module, name, method, replace) => {
    let proto;
    try { proto = Bokeh.require(module)[name].prototype } catch (e) { return }
    if (proto == null || typeof proto[method] !== "function") return;
    const original = proto[method];
    proto[method] = replace(original);
    proto[method].unpatched = original;
  };
  patch("core/dom", "InlineStyleSheet", "_update",
        (update) => function (css) { if (this.el.textContent !== css) update.call(this, css) });
  patch("models/renderers/glyph_renderer", "GlyphRendererView", "update_position", () => function () {});
})();
"""

PAGE = Template("{% extends base %}{% block postamble %}<script>" + RESTYLE_LESS_SCRIPT + "</script>{% endblock %}")
"""doc.template for every page: Bokeh's page (`base`, its file.html), the script after BokehJS
has loaded and before the document is built."""
