//! Tests of the PNG figure module: files exist, are PNGs of the requested
//! size, are not blank and carry rendered text; bad input is an error, not a
//! panic; the amplitude spectrum matches closed forms.
#![cfg(feature = "plots")]

use kilc::report::{self, Landscape, Series};
use kilc::KilcError;
use std::f64::consts::PI;
use std::path::Path;

const SIZE: (u32, u32) = (1200, 800);

mod common;

// ------------------------------------------------------------ PNG checking

/// Decoded RGB8 pixels (the figures are written as RGB8).
fn decode(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(bytes);
    let mut reader = decoder.read_info().expect("PNG decodes");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("PNG frame");
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

fn luminance(p: &[u8]) -> f64 {
    0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64
}

/// Check a written figure: PNG of `size`, not blank, text in the title band.
fn check_figure(path: &Path, size: (u32, u32)) {
    let (bytes, header) = common::png::read(path);
    assert_eq!(header, size, "{}: IHDR size", path.display());
    let (w, h, px) = decode(&bytes);
    assert_eq!((w, h), size);
    assert_eq!(px.len(), (w * h * 3) as usize);
    // not blank: luminance variance across the image
    let n = (w * h) as f64;
    let lum: Vec<f64> = px.chunks_exact(3).map(luminance).collect();
    let mean = lum.iter().sum::<f64>() / n;
    let var = lum.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / n;
    assert!(var > 100.0, "{}: pixel variance {var} too small", path.display());
    let non_white = px.chunks_exact(3).filter(|p| p.iter().any(|c| *c < 250)).count();
    assert!(non_white as f64 > 0.01 * n, "{}: only {non_white} non-background pixels", path.display());
    // the title is centred at the top: dark pixels in the top band
    let band_h = (h as f64 * 0.06) as u32;
    let mut dark = 0;
    for y in 0..band_h {
        for x in w / 4..3 * w / 4 {
            let i = ((y * w + x) * 3) as usize;
            if luminance(&px[i..i + 3]) < 80.0 {
                dark += 1;
            }
        }
    }
    assert!(dark > 200, "{}: title text missing ({dark} dark pixels)", path.display());
}

fn assert_input_error(r: kilc::Result<impl std::fmt::Debug>, figure: &str, series: &str) {
    match r {
        Err(KilcError::Input { location, message }) => {
            let text = format!("{location}: {message}");
            assert!(text.contains(figure), "error '{text}' does not name {figure}");
            assert!(text.contains(series), "error '{text}' does not name {series}");
        }
        other => panic!("expected an input error naming {figure}/{series}, got {other:?}"),
    }
}

// ---------------------------------------------------------------- test data

struct Data {
    t: Vec<f64>,
    r: Vec<f64>,
    series: Vec<Series>,
}

/// A printer-like trial: two cubic 0.3 m moves with rests, N = 1200, Ts = 1 ms.
fn data() -> Data {
    let n: usize = 1200;
    let ts = 1e-3;
    let t: Vec<f64> = (0..n).map(|k| k as f64 * ts).collect();
    let cubic = |s: f64| {
        let s = s.clamp(0.0, 1.0);
        0.3 * (3.0 * s * s - 2.0 * s * s * s)
    };
    let r: Vec<f64> = t
        .iter()
        .map(|&t| {
            if t < 0.1 {
                0.0
            } else if t < 0.5 {
                cubic((t - 0.1) / 0.4)
            } else if t < 0.7 {
                0.3
            } else {
                0.3 - cubic((t - 0.7) / 0.4)
            }
        })
        .collect();
    let vel: Vec<f64> = (0..n)
        .map(|k| {
            let a = r[k.saturating_sub(1)];
            let b = r[(k + 1).min(n - 1)];
            (b - a) / (2.0 * ts)
        })
        .collect();
    let acc: Vec<f64> = (0..n)
        .map(|k| {
            let a = vel[k.saturating_sub(1)];
            let b = vel[(k + 1).min(n - 1)];
            (b - a) / (2.0 * ts)
        })
        .collect();
    let mk = |name: &str, e_gain: f64, f_gain: f64, phase: f64| Series {
        name: name.into(),
        error: (0..n).map(|k| e_gain * (acc[k] * 1e-3 + 0.2 * (k as f64 * 0.05 + phase).sin() * 1e-3)).collect(),
        feedforward: (0..n).map(|k| f_gain * (acc[k] + 0.3 * vel[k].signum() * (vel[k].abs() > 1e-6) as u8 as f64)).collect(),
    };
    let series = vec![mk("ILCBF (r'', sign(r'))", 1.0, 0.9, 0.0), mk("KILC (FIR + OBF)", 0.25, 1.0, 1.0)];
    Data { t, r, series }
}

fn landscape_grid() -> (Vec<f64>, Vec<f64>, Vec<Vec<f64>>) {
    let xs: Vec<f64> = (0..25).map(|i| 10f64.powf(-12.0 + 0.25 * i as f64)).collect();
    let ys: Vec<f64> = (0..20).map(|j| 0.5 + 0.025 * j as f64).collect();
    let values = ys
        .iter()
        .enumerate()
        .map(|(j, y)| {
            xs.iter()
                .enumerate()
                .map(|(i, x)| {
                    if i == 3 && j == 17 {
                        f64::NAN
                    } else {
                        let lx = x.log10() + 10.0;
                        5000.0 - 40.0 * lx * lx - 3000.0 * (y - 0.8).powi(2)
                    }
                })
                .collect()
        })
        .collect();
    (xs, ys, values)
}

fn impulse_data(n_ac: usize, n_c: usize) -> (Vec<f64>, Vec<f64>, Vec<(String, f64, f64)>) {
    let taus: Vec<i64> = (-(n_ac as i64)..=n_c as i64).collect();
    let theta: Vec<f64> = taus
        .iter()
        .map(|&t| {
            let t = t as f64;
            if t < 0.0 {
                -2e8 * (0.68f64).powf(-t) * (1.0 + 0.3 * (t * 0.7).cos())
            } else {
                3.4e8 * (0.141f64).powf(t) + 1e6 * (-0.05 * t).exp() * (0.3 * t).sin()
            }
        })
        .collect();
    let std: Vec<f64> = taus.iter().map(|&t| 2e6 * (1.0 + 0.02 * (t as f64).abs())).collect();
    let nl = vec![("coulomb".to_string(), 0.2987, 0.0042), ("acceleration".to_string(), 1.05e-3, 2.2e-5)];
    (theta, std, nl)
}

fn spectra_signals(d: &Data) -> Vec<(String, Vec<f64>)> {
    d.series.iter().map(|s| (format!("{} error [m]", s.name), s.error.clone())).collect()
}

fn convergence_runs() -> Vec<(String, Vec<f64>, Vec<f64>)> {
    let ilcbf_rmse: Vec<f64> = (0..10).map(|j| 2.0e-3 + 8e-3 * 0.4f64.powi(j)).collect();
    let ilcbf_max: Vec<f64> = ilcbf_rmse.iter().map(|v| 4.3 * v).collect();
    let kilc_rmse: Vec<f64> = (0..10).map(|j| 1.0e-5 + 8e-3 * 0.15f64.powi(j)).collect();
    let kilc_max: Vec<f64> = kilc_rmse.iter().map(|v| 4.0 * v).collect();
    vec![("ILCBF".to_string(), ilcbf_rmse, ilcbf_max), ("KILC tuned TC".to_string(), kilc_rmse, kilc_max)]
}

fn ranking_bars() -> Vec<(String, f64)> {
    vec![
        ("obf (paper poles)".to_string(), 10812.4),
        ("tc".to_string(), 11342.9),
        ("dc".to_string(), 11340.1),
        ("ss".to_string(), 11290.5),
        ("identity (ridge)".to_string(), 10010.0),
        ("ilcbf".to_string(), 8000.0),
    ]
}

/// Render one of each figure into `dir`; returns the file names.
fn render_all(dir: &Path, size: (u32, u32)) -> Vec<String> {
    let d = data();
    let mut files = Vec::new();
    let p = |name: &str| dir.join(name);

    report::time_domain(&p("time_domain.png"), size, &d.t, &d.r, &d.series).unwrap();
    files.push("time_domain.png".to_string());

    report::convergence(&p("convergence.png"), size, &convergence_runs(), Some(1e-5)).unwrap();
    files.push("convergence.png".to_string());

    let (theta, std, nl) = impulse_data(100, 100);
    report::impulse_response(&p("impulse_response.png"), size, 100, 100, &theta, &std, &nl).unwrap();
    files.push("impulse_response.png".to_string());

    let (xs, ys, values) = landscape_grid();
    let grid: Vec<(f64, f64)> = xs.iter().step_by(4).flat_map(|&x| ys.iter().step_by(4).map(move |&y| (x, y))).collect();
    let l = Landscape {
        x_name: "gamma [m^2]",
        y_name: "beta_c",
        xs: &xs,
        ys: &ys,
        values: &values,
        log_x: true,
        log_y: false,
        grid_points: &grid,
        optimum: Some((1.1e-10, 0.79)),
        reference_point: Some((1e-9, 0.6, "paper's choice")),
    };
    report::evidence_landscape(&p("evidence_landscape.png"), size, &l).unwrap();
    files.push("evidence_landscape.png".to_string());

    report::family_ranking(&p("family_ranking.png"), size, &ranking_bars()).unwrap();
    files.push("family_ranking.png".to_string());

    let rec = &d.series[1].error;
    let pred: Vec<f64> = rec.iter().map(|e| 0.3 * e).collect();
    let pstd: Vec<f64> = rec.iter().map(|e| 2e-6 + 0.05 * e.abs()).collect();
    report::prediction_check(&p("prediction_check.png"), size, &d.t, rec, &pred, &pstd).unwrap();
    files.push("prediction_check.png".to_string());

    report::spectra(&p("spectra.png"), size, 1e-3, &spectra_signals(&d)).unwrap();
    files.push("spectra.png".to_string());
    files
}

// -------------------------------------------------------------------- tests

#[test]
fn every_figure_is_a_nonblank_png_of_the_requested_size() {
    let dir = tempfile::tempdir().unwrap();
    for size in [SIZE, (900, 600)] {
        let sub = dir.path().join(format!("{}x{}", size.0, size.1));
        let files = render_all(&sub, size);
        assert_eq!(files.len(), 7);
        for f in &files {
            check_figure(&sub.join(f), size);
        }
        // no temporary files left behind
        let names: Vec<String> = std::fs::read_dir(&sub).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().to_string()).collect();
        assert_eq!(names.len(), 7, "{names:?}");
    }
}

#[test]
fn png_bytes_match_the_written_file_and_are_deterministic() {
    let d = data();
    let a = report::time_domain_png(SIZE, &d.t, &d.r, &d.series).unwrap();
    let b = report::time_domain_png(SIZE, &d.t, &d.r, &d.series).unwrap();
    assert_eq!(a, b);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("td.png");
    report::time_domain(&path, SIZE, &d.t, &d.r, &d.series).unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), a);
}

#[test]
fn nan_and_inf_are_input_errors_not_panics() {
    let d = data();
    let mut bad = d.series.clone();
    bad[1].error[17] = f64::NAN;
    assert_input_error(report::time_domain_png(SIZE, &d.t, &d.r, &bad), "time_domain", "KILC (FIR + OBF) error");
    let mut bad = d.series.clone();
    bad[0].feedforward[3] = f64::INFINITY;
    assert_input_error(report::time_domain_png(SIZE, &d.t, &d.r, &bad), "time_domain", "feedforward");
    let mut r = d.r.clone();
    r[0] = f64::NAN;
    assert_input_error(report::time_domain_png(SIZE, &d.t, &r, &d.series), "time_domain", "reference");

    let mut runs = convergence_runs();
    runs[0].1[2] = f64::NAN;
    assert_input_error(report::convergence_png(SIZE, &runs, None), "convergence", "ILCBF RMSE");
    assert_input_error(report::convergence_png(SIZE, &convergence_runs(), Some(f64::NAN)), "convergence", "noise floor");

    let (mut theta, std, nl) = impulse_data(5, 7);
    theta[4] = f64::NAN;
    assert_input_error(report::impulse_response_png(SIZE, 5, 7, &theta, &std, &nl), "impulse_response", "theta");
    let (theta, std, mut nl) = impulse_data(5, 7);
    nl[0].2 = f64::NAN;
    assert_input_error(report::impulse_response_png(SIZE, 5, 7, &theta, &std, &nl), "impulse_response", "coulomb std");

    let (xs, ys, values) = landscape_grid();
    let mut bad_xs = xs.clone();
    bad_xs[2] = f64::NAN;
    let mut l = Landscape {
        x_name: "gamma",
        y_name: "beta",
        xs: &bad_xs,
        ys: &ys,
        values: &values,
        log_x: true,
        log_y: false,
        grid_points: &[],
        optimum: Some((f64::NAN, 0.7)),
        reference_point: None,
    };
    assert_input_error(report::evidence_landscape_png(SIZE, &l), "evidence_landscape", "gamma");
    l.xs = &xs;
    assert_input_error(report::evidence_landscape_png(SIZE, &l), "evidence_landscape", "optimum");
    l.optimum = None;
    let mut inf_values = values.clone();
    inf_values[1][1] = f64::INFINITY;
    l.values = &inf_values;
    assert_input_error(report::evidence_landscape_png(SIZE, &l), "evidence_landscape", "values");
    let all_nan: Vec<Vec<f64>> = values.iter().map(|r| vec![f64::NAN; r.len()]).collect();
    l.values = &all_nan;
    assert_input_error(report::evidence_landscape_png(SIZE, &l), "evidence_landscape", "values");

    let mut bars = ranking_bars();
    bars[2].1 = f64::NAN;
    assert_input_error(report::family_ranking_png(SIZE, &bars), "family_ranking", "dc");

    let mut pred = d.series[0].error.clone();
    pred[5] = f64::NEG_INFINITY;
    assert_input_error(
        report::prediction_check_png(SIZE, &d.t, &d.series[0].error, &pred, &vec![1e-6; d.t.len()]),
        "prediction_check",
        "predicted error",
    );

    let mut sig = spectra_signals(&d);
    sig[0].1[100] = f64::NAN;
    assert_input_error(report::spectra_png(SIZE, 1e-3, &sig), "spectra", &sig[0].0.clone());
    assert_input_error(report::spectra_png(SIZE, f64::NAN, &spectra_signals(&d)), "spectra", "ts");
}

#[test]
fn empty_and_mismatched_inputs_are_input_errors() {
    let d = data();
    assert_input_error(report::time_domain_png(SIZE, &d.t, &d.r, &[]), "time_domain", "series");
    assert_input_error(report::time_domain_png(SIZE, &[], &[], &d.series), "time_domain", "'t'");
    let mut short = d.series.clone();
    short[0].error.pop();
    assert_input_error(report::time_domain_png(SIZE, &d.t, &d.r, &short), "time_domain", "ILCBF (r'', sign(r')) error");
    assert_input_error(report::convergence_png(SIZE, &[], None), "convergence", "runs");
    let mut runs = convergence_runs();
    runs[1].2.pop();
    assert_input_error(report::convergence_png(SIZE, &runs, None), "convergence", "KILC tuned TC max abs error");
    let mut runs = convergence_runs();
    runs[0].1[0] = 0.0;
    assert_input_error(report::convergence_png(SIZE, &runs, None), "convergence", "log axis");

    let (theta, std, nl) = impulse_data(5, 7);
    assert_input_error(report::impulse_response_png(SIZE, 5, 6, &theta, &std, &nl), "impulse_response", "theta");
    assert_input_error(report::impulse_response_png(SIZE, 5, 7, &theta, &std[1..], &nl), "impulse_response", "theta std");

    let (xs, ys, values) = landscape_grid();
    let l = Landscape {
        x_name: "gamma",
        y_name: "beta",
        xs: &xs,
        ys: &ys[1..],
        values: &values,
        log_x: true,
        log_y: false,
        grid_points: &[],
        optimum: None,
        reference_point: None,
    };
    assert_input_error(report::evidence_landscape_png(SIZE, &l), "evidence_landscape", "beta");
    let rev: Vec<f64> = xs.iter().rev().copied().collect();
    let l = Landscape { xs: &rev, ys: &ys, ..l };
    assert_input_error(report::evidence_landscape_png(SIZE, &l), "evidence_landscape", "increasing");

    assert_input_error(report::family_ranking_png(SIZE, &[]), "family_ranking", "bars");
    assert_input_error(report::prediction_check_png(SIZE, &d.t, &d.r, &d.r[1..], &d.r), "prediction_check", "predicted error");
    let neg = vec![-1e-6; d.t.len()];
    assert_input_error(report::prediction_check_png(SIZE, &d.t, &d.r, &d.r, &neg), "prediction_check", "predicted std");
    assert_input_error(report::spectra_png(SIZE, 1e-3, &[]), "spectra", "signals");
    assert_input_error(report::spectra_png(SIZE, 1e-3, &[("x".to_string(), vec![1.0, 2.0])]), "spectra", "'x'");
    // figure size out of range
    assert_input_error(report::family_ranking_png((10, 10), &ranking_bars()), "family_ranking", "size");
}

#[test]
fn single_entries_and_constant_data_render() {
    // degenerate but valid data: one bar, constant signals, one grid cell
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("one_bar.png");
    report::family_ranking(&p, SIZE, &[("tc".to_string(), -12.5)]).unwrap();
    check_figure(&p, SIZE);
    let t: Vec<f64> = (0..50).map(|k| k as f64 * 1e-3).collect();
    let zeros = vec![0.0; 50];
    let s = vec![Series { name: "flat".into(), error: zeros.clone(), feedforward: zeros.clone() }];
    let p = dir.path().join("flat.png");
    report::time_domain(&p, SIZE, &t, &zeros, &s).unwrap();
    check_figure(&p, SIZE);
    let p = dir.path().join("flat_spectrum.png");
    report::spectra(&p, SIZE, 1e-3, &[("zero".to_string(), zeros.clone())]).unwrap();
    check_figure(&p, SIZE);
    let values = vec![vec![3.0]];
    let l = Landscape {
        x_name: "a",
        y_name: "b",
        xs: &[1.0],
        ys: &[2.0],
        values: &values,
        log_x: false,
        log_y: false,
        grid_points: &[(1.0, 2.0)],
        optimum: Some((1.0, 2.0)),
        reference_point: None,
    };
    let p = dir.path().join("one_cell.png");
    report::evidence_landscape(&p, SIZE, &l).unwrap();
    check_figure(&p, SIZE);
    let p = dir.path().join("no_nl.png");
    report::impulse_response(&p, SIZE, 0, 3, &[1.0, 2.0, 3.0, 4.0], &[0.0; 4], &[]).unwrap();
    check_figure(&p, SIZE);
}

#[test]
fn write_error_names_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let blocker = dir.path().join("file");
    std::fs::write(&blocker, b"x").unwrap();
    let path = blocker.join("sub").join("fig.png");
    match report::family_ranking(&path, SIZE, &ranking_bars()) {
        Err(KilcError::Io { path: p, .. }) => assert!(p.contains("file"), "{p}"),
        other => panic!("expected an I/O error, got {other:?}"),
    }
}

// ---------------------------------------------------------------- spectrum

fn check_sine(n: usize, k: usize, amp: f64, phase: f64) {
    let ts = 1e-3;
    let x: Vec<f64> = (0..n).map(|j| amp * (2.0 * PI * k as f64 * j as f64 / n as f64 + phase).cos()).collect();
    let (f, a) = report::amplitude_spectrum(&x, ts);
    assert_eq!(f.len(), n / 2 + 1);
    assert_eq!(a.len(), n / 2 + 1);
    let fk = k as f64 / (n as f64 * ts);
    let (imax, amax) = a.iter().enumerate().fold((0, 0.0), |m, (i, v)| if *v > m.1 { (i, *v) } else { m });
    assert_eq!(imax, k, "N = {n}: peak bin");
    assert!((f[imax] - fk).abs() < 1e-9 * fk, "N = {n}: peak frequency {}", f[imax]);
    assert!((amax - amp).abs() < 1e-9 * amp, "N = {n}: peak amplitude {amax} vs {amp}");
    // Hann main lobe: A/2 on both neighbours, (numerically) zero elsewhere
    assert!((a[k - 1] - amp / 2.0).abs() < 1e-9 * amp);
    assert!((a[k + 1] - amp / 2.0).abs() < 1e-9 * amp);
    for (i, v) in a.iter().enumerate() {
        if i + 1 < k || i > k + 1 {
            assert!(*v < 1e-9 * amp, "N = {n}: leakage {v} at bin {i}");
        }
    }
    // Nyquist and frequency spacing
    assert!((f[f.len() - 1] - (n / 2) as f64 / (n as f64 * ts)).abs() < 1e-9);
    assert!(f[f.len() - 1] <= 0.5 / ts + 1e-9);
}

#[test]
fn amplitude_spectrum_of_a_bin_sine_peaks_with_its_amplitude() {
    check_sine(1024, 37, 0.7, 0.3); // radix-2 path
    check_sine(1200, 50, 2.5e-3, -1.1); // Bluestein path (printer length)
    check_sine(999, 123, 1.0, 0.0); // odd length
    check_sine(4096, 2000, 3.0, 2.0);
}

#[test]
fn amplitude_spectrum_dc_and_edge_cases() {
    let (f, a) = report::amplitude_spectrum(&vec![-0.4; 300], 0.01);
    assert_eq!(f[0], 0.0);
    assert!((a[0] - 0.4).abs() < 1e-12);
    // Hann: X_1 = -c N / 4, which the single-sided scaling doubles to |c|
    assert!((a[1] - 0.4).abs() < 1e-12);
    assert!(a[2..].iter().all(|v| *v < 1e-12));
    // Nyquist-frequency alternation (even N): amplitude A at N/2
    let x: Vec<f64> = (0..64).map(|j| if j % 2 == 0 { 1.5 } else { -1.5 }).collect();
    let (_, a) = report::amplitude_spectrum(&x, 1e-3);
    assert!((a[32] - 1.5).abs() < 1e-12);
    assert_eq!(report::amplitude_spectrum(&[], 1e-3), (vec![], vec![]));
    assert_eq!(report::amplitude_spectrum(&[-2.0], 1e-3), (vec![0.0], vec![2.0]));
}

#[test]
fn amplitude_spectrum_matches_a_direct_dft() {
    // pseudo-random signal, O(N^2) reference DFT of the Hann-windowed data
    for n in [64usize, 100, 257] {
        let mut g = common::lcg::Lcg(12345);
        let x: Vec<f64> = (0..n).map(|_| g.centered()).collect();
        let (_, a) = report::amplitude_spectrum(&x, 1.0);
        for (k, ak) in a.iter().enumerate() {
            let (mut re, mut im) = (0.0, 0.0);
            for (j, v) in x.iter().enumerate() {
                let w = 0.5 * (1.0 - (2.0 * PI * j as f64 / n as f64).cos());
                let ang = -2.0 * PI * (k * j) as f64 / n as f64;
                re += v * w * ang.cos();
                im += v * w * ang.sin();
            }
            let edge = k == 0 || (n % 2 == 0 && k == n / 2);
            let expect = (if edge { 1.0 } else { 2.0 }) * re.hypot(im) / (n as f64 / 2.0);
            assert!((ak - expect).abs() < 1e-10, "N = {n}, bin {k}: {ak} vs {expect}");
        }
    }
}

// ------------------------------------------------------------------- index

#[test]
fn index_md_lists_figures_and_key_numbers() {
    let entries = vec![
        ("time_domain.png".to_string(), "error and feedforward per method".to_string()),
        ("convergence.png".to_string(), "RMSE | max\nper trial".to_string()),
    ];
    let keys = vec![("best family".to_string(), "tc".to_string()), ("RMSE after 10 trials [mm]".to_string(), "0.0101".to_string())];
    let md = report::index_md(&entries, &keys);
    assert!(md.starts_with("# "));
    assert!(md.contains("[`time_domain.png`](time_domain.png): error and feedforward per method"));
    assert!(md.contains("RMSE \\| max per trial"));
    assert!(md.contains("| best family | tc |"));
    assert!(md.contains("| RMSE after 10 trials [mm] | 0.0101 |"));
    assert!(md.contains("![convergence.png](convergence.png)"));
    let empty = report::index_md(&[], &[]);
    assert!(empty.contains("(none)"));
}

// ---------------------------------------------------------------- examples

/// Render one example of each figure into /tmp/report-examples for looking.
#[test]
#[ignore]
fn render_examples() {
    let dir = Path::new("/tmp/report-examples");
    std::fs::create_dir_all(dir).unwrap();
    let files = render_all(dir, SIZE);
    let entries: Vec<(String, String)> = files.iter().map(|f| (f.clone(), format!("example {f}"))).collect();
    std::fs::write(dir.join("index.md"), report::index_md(&entries, &[("example".into(), "yes".into())])).unwrap();
    for f in &files {
        check_figure(&dir.join(f), SIZE);
    }
}
