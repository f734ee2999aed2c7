"""The page's HTML: Bokeh's own, and one script that makes BokehJS restyle the page less.

BokehJS (3.9.2) writes each renderer's positioning stylesheet (a `<style>` element's text) at
every paint, whether or not it changed, and setting a style element's text makes the browser
recompute the styles of everything under it at the next read of a computed style, which BokehJS
makes several times per renderer and paint (its visual properties may be themed by CSS
variables, bokeh/bokeh#15286). A page update cost about 32 style recalculations; with the
script, which leaves a stylesheet's text alone when it would be set to what it already is, about
8 (Chromium's `RecalcStyleCount` over the updates of a live page; docs/dashboard.md). What is
drawn is the same: the stylesheets hold the same text either way.

The script finds BokehJS's `InlineStyleSheet` through `Bokeh.require`; where a Bokeh version
has none, it does nothing, and the page works as it would without it.
"""

from __future__ import annotations

from jinja2 import Template

SAME_TEXT_SCRIPT = """
(() => {
  let sheet;
  try { sheet = Bokeh.require("core/dom").InlineStyleSheet.prototype } catch (e) { return }
  if (sheet == null || typeof sheet._update !== "function") return;
  const update = sheet._update;
  sheet._update = function (css) { if (this.el.textContent !== css) update.call(this, css) };
  sheet._update.unpatched = update;  // for the test that counts what it saves
})();
"""

PAGE = Template("{% extends base %}{% block postamble %}<script>" + SAME_TEXT_SCRIPT + "</script>{% endblock %}")
"""doc.template for every page: Bokeh's page (`base`, its file.html), the script after BokehJS
has loaded and before the document is built."""
