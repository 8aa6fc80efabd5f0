//! `--format c`: one self-contained C99 header with the taps as `static const`
//! arrays and a streaming ring-buffer filter (no allocation, no libm).
//!
//! The interface is fixed: `kilc_ff_state`, `kilc_ff_init`, `kilc_ff_step`
//! (the reference `KILC_FF_PREVIEW` samples ahead in, `f` of the current
//! sample out), `kilc_ff_end` (marks the end of a finite record, for apply's
//! edge rule), and the macros `KILC_FF_PREVIEW`, `KILC_FF_TAPS`,
//! `KILC_FF_SAMPLE_TIME`. `kilc_ff_step` performs the operations of
//! [`super::filter::stream`] in the same order.
use super::filter::{definition, Filter, DIFFERENCES, EDGES};
use super::fixed::Quantised;
use super::physical::Physical;
use crate::basis::Nonlinear;
use std::fmt::Write;

/// What the header is made of.
#[derive(Debug, Clone, Copy)]
pub struct Header<'a> {
    /// The filter.
    pub filter: &'a Filter,
    /// `float` arithmetic instead of `double`.
    pub float: bool,
    /// Integer taps and their scale, for `--fixed`.
    pub fixed: Option<&'a Quantised>,
    /// Derivative gains of the reduced filter, for `--physical` (macros only).
    pub physical: Option<&'a Physical>,
    /// The posterior file, named in the comment.
    pub origin: &'a str,
}

/// A C literal of the real type for `x`.
fn lit(x: f64, float: bool) -> String {
    if float {
        format!("{:e}f", x as f32)
    } else {
        format!("{x:e}")
    }
}

/// The array body: one value per line with its name as a comment.
fn array(values: &[String], names: &[String]) -> String {
    if values.is_empty() {
        return "    0 /* none: the array is never read */\n".into();
    }
    values.iter().zip(names).map(|(v, n)| format!("    {v}, /* {n} */\n")).collect()
}

fn column_call(nl: Nonlinear) -> &'static str {
    match nl {
        Nonlinear::Coulomb => "kilc_ff_sign(kilc_ff_d1(s, 0, t))",
        Nonlinear::Velocity => "kilc_ff_d1(s, 0, t)",
        Nonlinear::Acceleration => "kilc_ff_d2(s, t)",
        Nonlinear::Jerk => "kilc_ff_d1(s, 1, t)",
        Nonlinear::Snap => "kilc_ff_d1(s, 2, t)",
    }
}

const BODY: &str = r#"
/* r(i) for i within the window: buffer slot of the sample fed k - i calls ago. */
static inline kilc_ff_real kilc_ff_r(const kilc_ff_state *s, long long i) {
    return s->buf[s->pos + KILC_FF_BUFFER - (int)(s->fed - 1 - i)];
}

/* D2 r(i) = (r(i+1) - 2 r(i) + r(i-1)) / Ts^2, 0 at the first and last sample. */
static inline kilc_ff_real kilc_ff_d2(const kilc_ff_state *s, long long i) {
    if (i <= 0 || (s->closed && i >= s->last)) {
        return (kilc_ff_real)0;
    }
    return (kilc_ff_r(s, i + 1) - (kilc_ff_real)2 * kilc_ff_r(s, i) + kilc_ff_r(s, i - 1)) / (kilc_ff_ts * kilc_ff_ts);
}

static inline kilc_ff_real kilc_ff_seq(const kilc_ff_state *s, int k, long long i);

/* D1 of sequence k (0: r, 1: D2 r, 2: D1 D2 r) at i, one-sided at the record's ends. */
static inline kilc_ff_real kilc_ff_d1(const kilc_ff_state *s, int k, long long i) {
    if (s->closed && s->last < 1) {
        return (kilc_ff_real)0;
    }
    if (i == 0) {
        return (kilc_ff_seq(s, k, 1) - kilc_ff_seq(s, k, 0)) / kilc_ff_ts;
    }
    if (s->closed && i == s->last) {
        return (kilc_ff_seq(s, k, i) - kilc_ff_seq(s, k, i - 1)) / kilc_ff_ts;
    }
    return (kilc_ff_seq(s, k, i + 1) - kilc_ff_seq(s, k, i - 1)) / ((kilc_ff_real)2 * kilc_ff_ts);
}

static inline kilc_ff_real kilc_ff_seq(const kilc_ff_state *s, int k, long long i) {
    if (k == 0) {
        return kilc_ff_r(s, i);
    }
    if (k == 1) {
        return kilc_ff_d2(s, i);
    }
    return kilc_ff_d1(s, 1, i);
}

static inline kilc_ff_real kilc_ff_sign(kilc_ff_real v) {
    return v > (kilc_ff_real)0 ? (kilc_ff_real)1 : (v < (kilc_ff_real)0 ? (kilc_ff_real)-1 : (kilc_ff_real)0);
}

/* Start a record: empty history (r = 0 before it), end not marked. */
static inline void kilc_ff_init(kilc_ff_state *s) {
    int i;
    for (i = 0; i < 2 * KILC_FF_BUFFER; ++i) {
        s->buf[i] = (kilc_ff_real)0;
    }
    s->pos = 0;
    s->closed = 0;
    s->fed = 0;
    s->last = 0;
}

/* Mark the end of the record: the last sample passed to kilc_ff_step was its
   last (index N-1). Later inputs are read as 0 and the nonlinear columns use
   the one-sided differences at the last sample, as apply does. A controller
   that runs without end never calls it. */
static inline void kilc_ff_end(kilc_ff_state *s) {
    if (!s->closed) {
        s->closed = 1;
        s->last = s->fed - 1;
    }
}

/* One sample: r_ahead = r(t + KILC_FF_PREVIEW) in, f(t) out. The first
   KILC_FF_PREVIEW calls return 0 (t < 0); after the end is marked, calls past
   the record's last sample return 0. */
static inline kilc_ff_real kilc_ff_step(kilc_ff_state *s, kilc_ff_real r_ahead) {
    long long t;
    kilc_ff_real acc = (kilc_ff_real)0;
    const kilc_ff_real *w;
    int j;
    if (s->closed) {
        r_ahead = (kilc_ff_real)0;
    }
    s->pos = s->pos + 1 == KILC_FF_BUFFER ? 0 : s->pos + 1;
    s->buf[s->pos] = r_ahead;
    s->buf[s->pos + KILC_FF_BUFFER] = r_ahead;
    s->fed += 1;
    t = s->fed - 1 - KILC_FF_PREVIEW;
    if (t < 0 || (s->closed && t > s->last)) {
        return (kilc_ff_real)0;
    }
    /* w[-j] = r(t + KILC_FF_N_AC - j), the sample of tap j */
    w = &s->buf[s->pos + KILC_FF_BUFFER - (KILC_FF_PREVIEW - KILC_FF_N_AC)];
    for (j = 0; j < KILC_FF_TAPS; ++j) {
        acc = acc + (kilc_ff_real)kilc_ff_taps[j] * w[-j];
    }
"#;

/// The header text.
pub fn header(h: &Header) -> String {
    let f = h.filter;
    let real = if h.float { "float" } else { "double" };
    let mut s = String::new();
    let _ = writeln!(s, "/* kilc feedforward filter, generated by kilc-tune export from {}", h.origin.replace("*/", "* /"));
    let _ = writeln!(s, "   posterior digest {}", f.digest);
    s.push('\n');
    let _ = writeln!(s, "   f(t) = sum_i kilc_ff_taps[i] r(t + KILC_FF_N_AC - i)  (FIR taps tau = i - n_ac, time order)");
    for (k, (nl, _)) in f.nonlinear.iter().enumerate() {
        let _ = writeln!(s, "        + kilc_ff_gains[{k}] * {}  ({}: {})", nl.name(), nl.name(), definition(*nl));
    }
    if let Some(q) = h.fixed {
        let _ = writeln!(
            s,
            "   all times KILC_FF_TAP_LSB: taps and gains are {} integers, KILC_FF_TAP_LSB = {:e} per step",
            q.format.name(),
            q.lsb
        );
    }
    let _ = writeln!(s, "   {DIFFERENCES}.");
    let _ = writeln!(s, "   Edges: {EDGES}.");
    let _ = writeln!(s, "   Units: r in the model's output unit (the trials' r), f in its input unit (the trials' f).");
    let _ = writeln!(
        s,
        "   Preview: the caller passes r(t + KILC_FF_PREVIEW) = r(t + {}); n_ac = {}{}.",
        f.preview,
        f.n_ac,
        if f.preview > f.n_ac { "; the preview is longer than n_ac for the derivative stencil of the nonlinear columns" } else { "" }
    );
    s.push('\n');
    let _ = writeln!(s, "   Use: kilc_ff_state s; kilc_ff_init(&s);");
    let _ = writeln!(s, "        for (k = 0; k < N + KILC_FF_PREVIEW; ++k) {{");
    let _ = writeln!(s, "            if (k == N) kilc_ff_end(&s);           (only for a finite record: apply's edge rule)");
    let _ = writeln!(s, "            y = kilc_ff_step(&s, k < N ? r[k] : 0);");
    let _ = writeln!(s, "            if (k >= KILC_FF_PREVIEW) f[k - KILC_FF_PREVIEW] = y;");
    let _ = writeln!(s, "        }}");
    let _ = writeln!(s, "   reproduces kilc-tune apply's f sample for sample (to the last bit without floating-point");
    let _ = writeln!(s, "   contraction, -ffp-contract=off; to rounding otherwise). C99, no allocation, no libm. */");
    let _ = writeln!(s, "#ifndef KILC_FF_H\n#define KILC_FF_H\n");
    if h.fixed.is_some() {
        let _ = writeln!(s, "#include <stdint.h>\n");
    }
    let _ = writeln!(s, "#define KILC_FF_PREVIEW {}", f.preview);
    let _ = writeln!(s, "#define KILC_FF_TAPS {}", f.taps.len());
    let _ = writeln!(s, "#define KILC_FF_SAMPLE_TIME {:e}", f.sample_time);
    let _ = writeln!(s, "#define KILC_FF_N_AC {}", f.n_ac);
    let _ = writeln!(s, "#define KILC_FF_N_C {}", f.n_c);
    let _ = writeln!(s, "#define KILC_FF_HISTORY {}", f.history);
    let _ = writeln!(s, "#define KILC_FF_BUFFER (KILC_FF_PREVIEW + 1 + KILC_FF_HISTORY)");
    let _ = writeln!(s, "#define KILC_FF_NONLINEAR {}", f.nonlinear.len());
    let _ = writeln!(s, "#define KILC_FF_FLOAT {}", u8::from(h.float));
    let _ = writeln!(s, "#define KILC_FF_DIGEST \"{}\"", f.digest);
    if let Some(q) = h.fixed {
        let _ = writeln!(s, "#define KILC_FF_FIXED_BITS {}", q.format.bits());
        let _ = writeln!(s, "#define KILC_FF_TAP_LSB {:e}", q.lsb);
    }
    if let Some(p) = h.physical {
        let _ = writeln!(s, "/* Reduced filter (--physical; not used by kilc_ff_step): f ~= K_V r' + K_A r'' + K_J r''' + K_S r''''");
        let _ = writeln!(s, "   plus the nonlinear columns other than velocity, acceleration, jerk and snap (their gains are in K_*). */");
        for (name, k) in ["K_V", "K_A", "K_J", "K_S"].iter().zip(p.total(f)) {
            let _ = writeln!(s, "#define KILC_FF_PHYSICAL_{name} {k:e}");
        }
    }
    let tap_t = h.fixed.map_or(real, |q| q.format.c_type());
    let _ = writeln!(s, "\ntypedef {real} kilc_ff_real;\n");
    let _ =
        writeln!(s, "/* The filter's state: a ring buffer over the reference (each sample stored twice, so the window is contiguous). */");
    let _ = writeln!(s, "typedef struct {{\n    kilc_ff_real buf[2 * KILC_FF_BUFFER];\n    int pos;\n    int closed;\n    long long fed;\n    long long last;\n}} kilc_ff_state;\n");
    let _ = writeln!(s, "static const kilc_ff_real kilc_ff_ts = (kilc_ff_real)KILC_FF_SAMPLE_TIME;\n");
    let names: Vec<String> = (0..f.taps.len()).map(|i| f.tap_name(i)).collect();
    let (taps, gains): (Vec<String>, Vec<String>) = match h.fixed {
        Some(q) => (q.taps.iter().map(|v| v.to_string()).collect(), q.gains.iter().map(|v| v.to_string()).collect()),
        None => (f.taps.iter().map(|&v| lit(v, h.float)).collect(), f.nonlinear.iter().map(|&(_, g)| lit(g, h.float)).collect()),
    };
    let _ = write!(s, "static const {tap_t} kilc_ff_taps[KILC_FF_TAPS > 0 ? KILC_FF_TAPS : 1] = {{\n{}}};\n\n", array(&taps, &names));
    let nl_names: Vec<String> = f.nonlinear.iter().map(|(nl, _)| nl.name().to_string()).collect();
    let _ = write!(
        s,
        "static const {tap_t} kilc_ff_gains[KILC_FF_NONLINEAR > 0 ? KILC_FF_NONLINEAR : 1] = {{\n{}}};\n",
        array(&gains, &nl_names)
    );
    s.push_str(BODY);
    for (k, (nl, _)) in f.nonlinear.iter().enumerate() {
        let _ = writeln!(s, "    acc = acc + (kilc_ff_real)kilc_ff_gains[{k}] * {}; /* {} */", column_call(*nl), nl.name());
    }
    match h.fixed {
        Some(_) => s.push_str("    return acc * (kilc_ff_real)KILC_FF_TAP_LSB;\n}\n"),
        None => s.push_str("    return acc;\n}\n"),
    }
    s.push_str("\n#endif /* KILC_FF_H */\n");
    s
}
