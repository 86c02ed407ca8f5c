//! Plot primitives of the session report, written as inline SVG by hand: line plots over time,
//! state timelines and histograms. Long series are reduced per pixel column (first, minimum,
//! maximum and last sample of each column) so that the drawing looks like the full-resolution
//! line and no peak is lost, while the page stays small.

use std::fmt::Write;

/// Width of line plots and histograms in SVG user units (CSS pixels at 100 %).
pub const PLOT_WIDTH: f64 = 640.0;
/// Width of a timeline: it is read across the whole session.
pub const TIMELINE_WIDTH: f64 = 1040.0;
/// Plots are not drawn wider than this factor of their own width, so that text never grows
/// beyond a comfortable size on a wide screen.
const MAX_SCALE: f64 = 1.4;
/// Left margin: room for tick labels and the rotated y-axis label.
const LEFT: f64 = 62.0;
const RIGHT: f64 = 14.0;
/// Top margin: title and legend.
const TOP: f64 = 40.0;
/// Bottom margin: tick labels and the x-axis label.
const BOTTOM: f64 = 40.0;

/// Colour of fault markers.
pub const FAULT_COLOR: &str = "#d62728";

/// How a series' line is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stroke {
    Solid,
    Dashed,
}

/// One line of a [`LinePlot`].
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// CSS colour.
    pub color: &'static str,
    pub stroke: Stroke,
    /// Points (x, y) in data units, sorted by x. A non-finite y breaks the line, and so does a
    /// step in x larger than [`LinePlot::max_gap`].
    pub points: Vec<(f64, f64)>,
}

/// A labelled vertical line (a fault, a deadline).
#[derive(Debug, Clone)]
pub struct Marker {
    /// Position in x data units.
    pub x: f64,
    /// Short label drawn at the top of the line.
    pub label: String,
    /// CSS colour.
    pub color: &'static str,
}

/// Shaded x intervals behind the lines (e.g. "motor power on"), with one legend entry.
#[derive(Debug, Clone, Default)]
pub struct Bands {
    /// Legend text; no legend entry when empty.
    pub name: String,
    /// CSS colour.
    pub color: &'static str,
    /// Intervals (start, end) in x data units.
    pub spans: Vec<(f64, f64)>,
}

/// A plot of one or more series over a shared x axis.
#[derive(Debug, Clone)]
pub struct LinePlot {
    /// Element id (for links and tests).
    pub id: String,
    pub title: String,
    /// Axis labels with their units, e.g. "time (s)".
    pub x_label: String,
    pub y_label: String,
    /// Range of the x axis in data units.
    pub x_range: (f64, f64),
    /// Values the y axis must include besides the data (e.g. zero for currents).
    pub y_include: Vec<f64>,
    /// The least span of the y axis (data units), centred on the data: a signal that barely
    /// moves (a joint at rest, whose readings flicker by one quantisation step) is drawn as the
    /// flat line it is, not stretched over the whole plot like a signal.
    pub y_min_span: f64,
    pub series: Vec<Series>,
    pub bands: Bands,
    pub markers: Vec<Marker>,
    /// A step in x larger than this (data units) is drawn as a gap, not a line across it.
    pub max_gap: f64,
    /// Total height in SVG units.
    pub height: f64,
}

/// Reduces `points` (sorted by x) to at most four per bucket of `buckets` equal slices of
/// `x_range`: the first, the minimum, the maximum and the last point of each, in their original
/// order. Drawn as a line at one bucket per pixel column this looks like the full series, and a
/// one-sample spike survives.
pub fn downsample_min_max(
    points: &[(f64, f64)],
    x_range: (f64, f64),
    buckets: usize,
) -> Vec<(f64, f64)> {
    let buckets = buckets.max(1);
    if points.len() <= 4 * buckets {
        return points.to_vec();
    }
    let (x0, x1) = x_range;
    let span = x1 - x0;
    let scale = if span > 0.0 && span.is_finite() {
        buckets as f64 / span
    } else {
        0.0
    };
    let last_bucket = (buckets - 1) as f64;
    let bucket = |x: f64| ((x - x0) * scale).floor().clamp(0.0, last_bucket) as usize;
    let mut out = Vec::with_capacity(4 * buckets);
    let mut i = 0;
    while i < points.len() {
        let b = bucket(points[i].0);
        let first = i;
        let (mut lo, mut hi) = (i, i);
        while i < points.len() && bucket(points[i].0) == b {
            if points[i].1 < points[lo].1 {
                lo = i;
            }
            if points[i].1 > points[hi].1 {
                hi = i;
            }
            i += 1;
        }
        let mut keep = [first, lo, hi, i - 1];
        keep.sort_unstable();
        let mut previous = None;
        for k in keep {
            if previous != Some(k) {
                out.push(points[k]);
                previous = Some(k);
            }
        }
    }
    out
}

/// Splits `points` into runs that are drawn as connected lines: a non-finite value or a step in
/// x above `max_gap` starts a new run.
fn runs(points: &[(f64, f64)], max_gap: f64) -> Vec<&[(f64, f64)]> {
    let mut out = Vec::new();
    let mut start = None::<usize>;
    for (i, &(x, y)) in points.iter().enumerate() {
        let finite = x.is_finite() && y.is_finite();
        match start {
            Some(s) if !finite => {
                out.push(&points[s..i]);
                start = None;
            }
            Some(s) if x - points[i - 1].0 > max_gap => {
                out.push(&points[s..i]);
                start = Some(i);
            }
            None if finite => start = Some(i),
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push(&points[s..]);
    }
    out
}

/// A step of 1, 2 or 5 times a power of ten that divides `span` into about `target` parts.
fn nice_step(span: f64, target: f64) -> f64 {
    let raw = span / target;
    let magnitude = 10f64.powf(raw.log10().floor());
    let norm = raw / magnitude;
    let factor = if norm < 1.5 {
        1.0
    } else if norm < 3.0 {
        2.0
    } else if norm < 7.0 {
        5.0
    } else {
        10.0
    };
    factor * magnitude
}

/// Tick positions inside `[lo, hi]` and the number of decimals their labels need.
fn ticks(lo: f64, hi: f64, target: f64) -> (Vec<f64>, usize) {
    let step = nice_step(hi - lo, target);
    if !(step.is_finite() && step > 0.0) {
        return (vec![lo], 0);
    }
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    let mut out = Vec::new();
    let mut k = (lo / step).ceil();
    while k * step <= hi + step * 1e-9 && out.len() < 50 {
        out.push(k * step);
        k += 1.0;
    }
    (out, decimals)
}

/// Formats a tick label, without "-0".
fn tick_label(v: f64, decimals: usize) -> String {
    let text = format!("{v:.decimals$}");
    if text
        .trim_start_matches('-')
        .chars()
        .all(|c| c == '0' || c == '.')
    {
        text.trim_start_matches('-').to_string()
    } else {
        text
    }
}

/// Expands a degenerate or non-finite range to something drawable.
fn usable_range(lo: f64, hi: f64) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    if hi > lo {
        return (lo, hi);
    }
    let pad = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
    (lo - pad, hi + pad)
}

/// Escapes text for HTML and SVG.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// Maps data coordinates to SVG coordinates inside the plot area.
#[derive(Debug, Clone, Copy)]
struct Frame {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    left: f64,
    right: f64,
    top: f64,
    bottom: f64,
}

impl Frame {
    fn new(x: (f64, f64), y: (f64, f64), width: f64, height: f64, left: f64, top: f64) -> Self {
        let (x0, x1) = usable_range(x.0, x.1);
        let (y0, y1) = usable_range(y.0, y.1);
        Self {
            x0,
            x1,
            y0,
            y1,
            left,
            right: width - RIGHT,
            top,
            bottom: height - BOTTOM,
        }
    }
    fn px(&self, x: f64) -> f64 {
        self.left + (x - self.x0) / (self.x1 - self.x0) * (self.right - self.left)
    }
    fn py(&self, y: f64) -> f64 {
        self.bottom - (y - self.y0) / (self.y1 - self.y0) * (self.bottom - self.top)
    }
    fn width_px(&self) -> usize {
        (self.right - self.left).max(1.0) as usize
    }
}

fn open_svg(out: &mut String, id: &str, title: &str, width: f64, height: f64) {
    let _ = write!(
        out,
        r#"<svg id="{}" class="plot" viewBox="0 0 {width} {height}" style="max-width:{:.0}px" xmlns="http://www.w3.org/2000/svg" role="img" aria-label="{}">"#,
        escape(id),
        width * MAX_SCALE,
        escape(title)
    );
    let _ = write!(
        out,
        r#"<text class="title" x="8" y="16">{}</text>"#,
        escape(title)
    );
}

/// Legend entries laid out from the left on the lines below the title, wrapping at the right
/// edge.
#[derive(Debug)]
struct Legend {
    left: f64,
    right: f64,
    x: f64,
    y: f64,
}

/// Height of one legend line.
const LEGEND_LINE: f64 = 15.0;

/// Width a legend entry takes.
fn legend_width(name: &str) -> f64 {
    30.0 + 6.5 * name.chars().count() as f64
}

impl Legend {
    fn new(left: f64, width: f64) -> Self {
        Self {
            left,
            right: width - RIGHT,
            x: left,
            y: 32.0,
        }
    }
    /// Lines a legend of these entries needs.
    fn rows(left: f64, width: f64, names: &[&str]) -> usize {
        let mut legend = Self::new(left, width);
        let mut rows = 1;
        for name in names {
            if legend.place(name) {
                rows += 1;
            }
        }
        rows
    }
    /// Reserves room for an entry; true if it started a new line.
    fn place(&mut self, name: &str) -> bool {
        let w = legend_width(name);
        let wrapped = self.x > self.left && self.x + w > self.right;
        if wrapped {
            self.x = self.left;
            self.y += LEGEND_LINE;
        }
        wrapped
    }
    fn line(&mut self, out: &mut String, name: &str, color: &str, stroke: Stroke) {
        self.place(name);
        let dash = if stroke == Stroke::Dashed {
            r#" stroke-dasharray="5 3""#
        } else {
            ""
        };
        let _ = write!(
            out,
            r#"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{color}" stroke-width="2"{dash}/><text class="legend" x="{:.1}" y="{:.1}">{}</text>"#,
            self.x,
            self.y - 4.0,
            self.x + 18.0,
            self.y - 4.0,
            self.x + 22.0,
            self.y,
            escape(name)
        );
        self.x += legend_width(name);
    }
    fn swatch(&mut self, out: &mut String, name: &str, color: &str) {
        self.place(name);
        let _ = write!(
            out,
            r##"<rect x="{:.1}" y="{:.1}" width="18" height="10" fill="{color}" stroke="#999" stroke-width="0.5"/><text class="legend" x="{:.1}" y="{:.1}">{}</text>"##,
            self.x,
            self.y - 9.0,
            self.x + 22.0,
            self.y,
            escape(name)
        );
        self.x += legend_width(name);
    }
}

fn x_axis(out: &mut String, f: &Frame, label: &str, grid: bool) {
    let (xt, xd) = ticks(f.x0, f.x1, 8.0);
    for x in xt {
        let px = f.px(x);
        if grid {
            let _ = write!(
                out,
                r#"<line class="grid" x1="{px:.1}" y1="{:.1}" x2="{px:.1}" y2="{:.1}"/>"#,
                f.top, f.bottom
            );
        }
        let _ = write!(
            out,
            r#"<text class="tick" x="{px:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            f.bottom + 14.0,
            tick_label(x, xd)
        );
    }
    let _ = write!(
        out,
        r#"<text class="axis" x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
        (f.left + f.right) / 2.0,
        f.bottom + 32.0,
        escape(label)
    );
}

fn y_label(out: &mut String, f: &Frame, label: &str) {
    let cy = (f.top + f.bottom) / 2.0;
    let _ = write!(
        out,
        r#"<text class="axis" transform="translate(14 {cy:.1}) rotate(-90)" text-anchor="middle">{}</text>"#,
        escape(label)
    );
}

fn plot_area(out: &mut String, f: &Frame) {
    let _ = write!(
        out,
        r#"<rect class="area" x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}"/>"#,
        f.left,
        f.top,
        f.right - f.left,
        f.bottom - f.top
    );
}

fn markers(out: &mut String, f: &Frame, markers: &[Marker]) {
    for (i, m) in markers.iter().enumerate() {
        if !(m.x >= f.x0 && m.x <= f.x1) {
            continue;
        }
        let px = f.px(m.x);
        // Labels of neighbouring markers are staggered in three rows, and turned to the left
        // of their line near the right edge, so that they do not overprint each other.
        let y = f.top + 10.0 + (i % 3) as f64 * 11.0;
        let label_w = 6.0 * m.label.chars().count() as f64;
        let (lx, anchor) = if px + 2.0 + label_w > f.right {
            (px - 2.0, "end")
        } else {
            (px + 2.0, "start")
        };
        let _ = write!(
            out,
            r#"<line x1="{px:.1}" y1="{:.1}" x2="{px:.1}" y2="{:.1}" stroke="{}" stroke-width="1.2" stroke-dasharray="4 2"/><text class="marker" x="{lx:.1}" y="{y:.1}" text-anchor="{anchor}" fill="{}">{}</text>"#,
            f.top,
            f.bottom,
            m.color,
            m.color,
            escape(&m.label)
        );
    }
}

/// The y range of a [`LinePlot`] before padding: its data within the x range, the values it
/// must include, widened about their middle to at least `y_min_span`.
pub fn y_axis_range(p: &LinePlot) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for s in &p.series {
        for &(x, y) in &s.points {
            if y.is_finite() && x >= p.x_range.0 && x <= p.x_range.1 {
                lo = lo.min(y);
                hi = hi.max(y);
            }
        }
    }
    for &v in &p.y_include {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo.is_finite() && hi.is_finite() && p.y_min_span.is_finite() && hi - lo < p.y_min_span {
        let middle = (lo + hi) / 2.0;
        lo = middle - p.y_min_span / 2.0;
        hi = middle + p.y_min_span / 2.0;
        // Keep what must be included (zero for currents) on the axis.
        for &v in &p.y_include {
            if v < lo {
                (lo, hi) = (v, v + p.y_min_span);
            } else if v > hi {
                (lo, hi) = (v - p.y_min_span, v);
            }
        }
    }
    usable_range(lo, hi)
}

/// Renders a [`LinePlot`] as one `<svg>` element.
pub fn line_plot(p: &LinePlot) -> String {
    let (lo, hi) = y_axis_range(p);
    let pad = (hi - lo) * 0.06;
    let mut legend_names: Vec<&str> = p.series.iter().map(|s| s.name.as_str()).collect();
    let show_bands = !p.bands.name.is_empty() && !p.bands.spans.is_empty();
    if show_bands {
        legend_names.push(&p.bands.name);
    }
    let top = TOP + (Legend::rows(LEFT, PLOT_WIDTH, &legend_names) - 1) as f64 * LEGEND_LINE;
    let f = Frame::new(
        p.x_range,
        (lo - pad, hi + pad),
        PLOT_WIDTH,
        p.height,
        LEFT,
        top,
    );

    let mut out = String::new();
    open_svg(&mut out, &p.id, &p.title, PLOT_WIDTH, p.height);
    let mut legend = Legend::new(LEFT, PLOT_WIDTH);
    for s in &p.series {
        legend.line(&mut out, &s.name, s.color, s.stroke);
    }
    if show_bands {
        legend.swatch(&mut out, &p.bands.name, p.bands.color);
    }
    plot_area(&mut out, &f);
    for &(a, b) in &p.bands.spans {
        let (a, b) = (a.max(f.x0), b.min(f.x1));
        if b > a {
            let _ = write!(
                out,
                r#"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{}"/>"#,
                f.px(a),
                f.top,
                (f.px(b) - f.px(a)).max(0.5),
                f.bottom - f.top,
                p.bands.color
            );
        }
    }
    let (yt, yd) = ticks(f.y0, f.y1, 5.0);
    for y in yt {
        let py = f.py(y);
        let _ = write!(
            out,
            r#"<line class="grid" x1="{:.1}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}"/><text class="tick" x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
            f.left,
            f.right,
            f.left - 4.0,
            py + 4.0,
            tick_label(y, yd)
        );
    }
    x_axis(&mut out, &f, &p.x_label, true);
    y_label(&mut out, &f, &p.y_label);
    for s in &p.series {
        let mut d = String::new();
        for run in runs(&s.points, p.max_gap) {
            let reduced = downsample_min_max(run, (f.x0, f.x1), f.width_px());
            let mut previous: Option<(i64, i64)> = None;
            for (k, &(x, y)) in reduced.iter().enumerate() {
                let (px, py) = (f.px(x), f.py(y));
                // Coordinates in tenths of a unit: points that coincide on screen are written once.
                let key = ((px * 10.0).round() as i64, (py * 10.0).round() as i64);
                if previous == Some(key) {
                    continue;
                }
                previous = Some(key);
                let cmd = if k == 0 { 'M' } else { 'L' };
                let _ = write!(d, "{cmd}{px:.1} {py:.1}");
            }
            if reduced.len() == 1 {
                // A lone sample is drawn as a short tick so that it is visible.
                let _ = write!(d, "h1");
            }
        }
        if d.is_empty() {
            continue;
        }
        let dash = if s.stroke == Stroke::Dashed {
            r#" stroke-dasharray="5 3""#
        } else {
            ""
        };
        let _ = write!(
            out,
            r#"<path class="line" d="{d}" stroke="{}"{dash}/>"#,
            s.color
        );
    }
    markers(&mut out, &f, &p.markers);
    out.push_str("</svg>");
    out
}

/// One value a [`Lane`] can take.
#[derive(Debug, Clone)]
pub struct Level {
    /// Name, written inside wide segments and in the legend.
    pub name: &'static str,
    /// CSS colour.
    pub color: &'static str,
    /// Where several values fall into one pixel column, the highest rank is drawn (faults over
    /// everything else, so that a short one is never hidden).
    pub rank: u8,
    /// Listed in the legend.
    pub in_legend: bool,
}

/// One row of a [`Timeline`]: a step function of levels over x.
#[derive(Debug, Clone)]
pub struct Lane {
    pub name: String,
    pub levels: Vec<Level>,
    /// (x where the value starts, index into `levels`), sorted by x; each value lasts until the
    /// next step or `end`.
    pub steps: Vec<(f64, usize)>,
    /// End of the last value.
    pub end: f64,
    /// Write level names inside segments wide enough for them.
    pub label_segments: bool,
}

/// Rows of coloured segments over a shared x axis (safety state, relay, inputs, mode).
#[derive(Debug, Clone)]
pub struct Timeline {
    pub id: String,
    pub title: String,
    pub x_label: String,
    pub x_range: (f64, f64),
    pub lanes: Vec<Lane>,
    pub markers: Vec<Marker>,
}

const LANE_HEIGHT: f64 = 22.0;
const LANE_GAP: f64 = 6.0;
const LANE_LEFT: f64 = 112.0;

/// Per pixel column of the frame, the highest-ranked level of `lane` present in it.
fn lane_columns(lane: &Lane, f: &Frame) -> Vec<Option<usize>> {
    let n = f.width_px();
    let mut cols: Vec<Option<usize>> = vec![None; n];
    let col_of = |x: f64| -> f64 { (f.px(x) - f.left).clamp(0.0, n as f64) };
    for (i, &(start, level)) in lane.steps.iter().enumerate() {
        let end = lane.steps.get(i + 1).map_or(lane.end, |s| s.0);
        if level >= lane.levels.len() || start.is_nan() || end.is_nan() || end < start {
            continue;
        }
        let a = col_of(start).floor() as usize;
        // A segment covers at least the column it starts in.
        let b = (col_of(end).ceil() as usize).max(a + 1).min(n);
        for c in cols.iter_mut().take(b).skip(a) {
            let better = match *c {
                None => true,
                Some(old) => lane.levels[level].rank > lane.levels[old].rank,
            };
            if better {
                *c = Some(level);
            }
        }
    }
    cols
}

/// Renders a [`Timeline`] as one `<svg>` element.
pub fn timeline(t: &Timeline) -> String {
    let legend_names: Vec<&str> = t
        .lanes
        .iter()
        .flat_map(|lane| lane.levels.iter().filter(|l| l.in_legend).map(|l| l.name))
        .collect();
    let w = TIMELINE_WIDTH;
    let top = TOP + (Legend::rows(LANE_LEFT, w, &legend_names) - 1) as f64 * LEGEND_LINE;
    let lanes_h = t.lanes.len() as f64 * (LANE_HEIGHT + LANE_GAP);
    let height = top + lanes_h + BOTTOM;
    let f = Frame::new(t.x_range, (0.0, 1.0), w, height, LANE_LEFT, top);
    let mut out = String::new();
    open_svg(&mut out, &t.id, &t.title, w, height);
    let mut legend = Legend::new(LANE_LEFT, w);
    for lane in &t.lanes {
        for level in lane.levels.iter().filter(|l| l.in_legend) {
            legend.swatch(&mut out, level.name, level.color);
        }
    }
    plot_area(&mut out, &f);
    x_axis(&mut out, &f, &t.x_label, true);
    for (k, lane) in t.lanes.iter().enumerate() {
        let y = top + LANE_GAP / 2.0 + k as f64 * (LANE_HEIGHT + LANE_GAP);
        let _ = write!(
            out,
            r#"<text class="tick" x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
            LANE_LEFT - 6.0,
            y + LANE_HEIGHT / 2.0 + 4.0,
            escape(&lane.name)
        );
        let cols = lane_columns(lane, &f);
        let mut c = 0;
        while c < cols.len() {
            let Some(level) = cols[c] else {
                c += 1;
                continue;
            };
            let start = c;
            while c < cols.len() && cols[c] == Some(level) {
                c += 1;
            }
            let x = f.left + start as f64;
            let w = (c - start) as f64;
            let l = &lane.levels[level];
            let _ = write!(
                out,
                r#"<rect x="{x:.1}" y="{y:.1}" width="{w:.1}" height="{LANE_HEIGHT}" fill="{}"/>"#,
                l.color
            );
            if lane.label_segments && w > 7.0 * l.name.len() as f64 + 8.0 {
                let _ = write!(
                    out,
                    r#"<text class="seg" x="{:.1}" y="{:.1}">{}</text>"#,
                    x + 4.0,
                    y + LANE_HEIGHT / 2.0 + 4.0,
                    escape(l.name)
                );
            }
        }
    }
    markers(&mut out, &f, &t.markers);
    out.push_str("</svg>");
    out
}

/// One bar of a [`Histogram`]: `[lo, hi)` in x data units and its count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bin {
    pub lo: f64,
    pub hi: f64,
    pub count: u64,
}

/// Bars of counts over x, on a logarithmic count axis so that rare long cycles stay visible.
#[derive(Debug, Clone)]
pub struct Histogram {
    pub id: String,
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub bins: Vec<Bin>,
    /// Bar colour.
    pub color: &'static str,
    /// Values beyond the last bin, drawn as one more bar in `overflow_color` with its own legend
    /// entry.
    pub overflow: Option<(Bin, String)>,
    pub overflow_color: &'static str,
    pub markers: Vec<Marker>,
    pub height: f64,
}

/// Renders a [`Histogram`] as one `<svg>` element.
pub fn histogram(h: &Histogram) -> String {
    let x_lo = h.bins.first().map_or(0.0, |b| b.lo);
    let mut x_hi = h.bins.last().map_or(1.0, |b| b.hi);
    if let Some((b, _)) = &h.overflow {
        x_hi = x_hi.max(b.hi);
    }
    for m in &h.markers {
        x_hi = x_hi.max(m.x * 1.02);
    }
    let max_count = h
        .bins
        .iter()
        .chain(h.overflow.as_ref().map(|(b, _)| b))
        .map(|b| b.count)
        .max()
        .unwrap_or(1)
        .max(1);
    // log10 scale from half a count (a single count still shows as a bar) to the next decade.
    let top_decade = (max_count as f64).log10().ceil().max(1.0);
    let f = Frame::new(
        (x_lo, x_hi),
        (0.5f64.log10(), top_decade),
        PLOT_WIDTH,
        h.height,
        LEFT,
        TOP,
    );
    let mut out = String::new();
    open_svg(&mut out, &h.id, &h.title, PLOT_WIDTH, h.height);
    let mut legend = Legend::new(LEFT, PLOT_WIDTH);
    legend.swatch(&mut out, "cycles per bin", h.color);
    if let Some((_, name)) = &h.overflow {
        legend.swatch(&mut out, name, h.overflow_color);
    }
    plot_area(&mut out, &f);
    let mut decade = 0.0;
    while decade <= top_decade {
        let py = f.py(decade);
        let _ = write!(
            out,
            r#"<line class="grid" x1="{:.1}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}"/><text class="tick" x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
            f.left,
            f.right,
            f.left - 4.0,
            py + 4.0,
            10f64.powf(decade) as u64
        );
        decade += 1.0;
    }
    x_axis(&mut out, &f, &h.x_label, false);
    y_label(&mut out, &f, &h.y_label);
    let bars = h.bins.iter().map(|b| (b, h.color));
    let overflow = h.overflow.iter().map(|(b, _)| (b, h.overflow_color));
    for (b, color) in bars.chain(overflow).filter(|(b, _)| b.count > 0) {
        let x = f.px(b.lo);
        let w = (f.px(b.hi) - x - 0.5).max(0.8);
        let y = f.py((b.count as f64).log10());
        let _ = write!(
            out,
            r#"<rect x="{x:.1}" y="{y:.1}" width="{w:.1}" height="{:.1}" fill="{}"><title>{:.0}–{:.0}: {}</title></rect>"#,
            f.bottom - y,
            color,
            b.lo,
            b.hi,
            b.count
        );
    }
    markers(&mut out, &f, &h.markers);
    out.push_str("</svg>");
    out
}
