//! The kernel part of the configuration JSON is the same text it always was
//! (DESIGN.md's `"family": ...` followed by the family's fields), whatever the
//! Rust types behind it; and each family's declarations (device form, default
//! sum) say what the documentation says.
use kilc::kernel::{default_sum, DeviceForm, KernelSpec, ObfParams, TcParams};

/// One specification of every family, as a configuration file writes it.
const WRITTEN: [&str; 7] = [
    r#"{"family":"tc","lambda_c":2.0,"beta_c":0.9,"lambda_ac":0.5,"beta_ac":0.8}"#,
    r#"{"family":"dc","lambda_c":2.0,"beta_c":0.9,"rho_c":0.5,"lambda_ac":0.5,"beta_ac":0.8,"rho_ac":-0.25}"#,
    r#"{"family":"ss","lambda_c":2.0,"beta_c":0.9,"lambda_ac":0.5,"beta_ac":0.8}"#,
    r#"{"family":"obf","causal_poles":[[0.5,0.25],[0.5,-0.25]],"anticausal_poles":[[-0.5,0.0]],"lambda":1.5}"#,
    r#"{"family":"obf","causal_poles":[[0.5,0.0]],"anticausal_poles":[],"lambda":1.5,"functions_c":3,"functions_ac":2,"decay":0.5}"#,
    r#"{"family":"identity","lambda":3.0}"#,
    r#"{"family":"sum","terms":[{"family":"obf","causal_poles":[[0.5,0.0]],"anticausal_poles":[],"lambda":1.0},{"family":"tc","lambda_c":1.0,"beta_c":0.5,"lambda_ac":1.0,"beta_ac":0.5}]}"#,
];

#[test]
fn every_family_reads_and_writes_its_json_byte_for_byte() {
    for text in WRITTEN {
        let spec: KernelSpec = serde_json::from_str(text).unwrap_or_else(|e| panic!("{text}: {e}"));
        assert_eq!(serde_json::to_string(&spec).unwrap(), text);
        let family = text.split('"').nth(3).unwrap();
        assert_eq!(spec.family(), family);
    }
}

#[test]
fn unknown_fields_and_families_are_refused_by_name() {
    let extra = r#"{"family":"tc","lambda_c":2.0,"beta_c":0.9,"lambda_ac":0.5,"beta_ac":0.8,"rho_c":0.1}"#;
    let e = serde_json::from_str::<KernelSpec>(extra).unwrap_err().to_string();
    assert!(e.contains("unknown field `rho_c`"), "{e}");
    let e = serde_json::from_str::<KernelSpec>(r#"{"family":"spline","lambda":1.0}"#).unwrap_err().to_string();
    assert!(e.contains("unknown variant `spline`"), "{e}");
    let e = serde_json::from_str::<KernelSpec>(r#"{"family":"identity"}"#).unwrap_err().to_string();
    assert!(e.contains("missing field `lambda`"), "{e}");
}

#[test]
fn device_forms_follow_the_factors() {
    // TC: W[i, j] = sqrt(lambda) beta^(e/2) s_j, the DC form with rho = sqrt(beta), s = sqrt(1 - beta).
    let tc = KernelSpec::Tc(TcParams { lambda_c: 4.0, beta_c: 0.64, lambda_ac: 9.0, beta_ac: 0.36 });
    match tc.family_impl().device_form(&tc) {
        DeviceForm::Closed(c) => {
            let want = |l: f64, b: f64| [l.sqrt(), b.sqrt(), b.sqrt(), (1.0 - b).sqrt()];
            for (got, want) in [(c.causal, want(4.0, 0.64)), (c.anticausal, want(9.0, 0.36))] {
                for (g, w) in got.iter().zip(want) {
                    assert!((g - w).abs() < 1e-15, "{got:?} {want:?}");
                }
            }
        }
        other => panic!("tc: {other:?}"),
    }
    // OBF: one group per real pole or conjugate pair; counts default to one function per listed pole.
    let obf = KernelSpec::Obf(ObfParams {
        causal_poles: vec![[0.5, -0.25], [0.1, 0.0], [0.5, 0.25]],
        anticausal_poles: vec![],
        lambda: 2.0,
        functions_c: None,
        functions_ac: None,
        decay: Some(0.5),
    });
    match obf.family_impl().device_form(&obf) {
        DeviceForm::Poles(p) => {
            assert_eq!((p.functions_c, p.functions_ac, p.lambda, p.decay), (3, 0, 2.0, 0.5));
            assert_eq!(p.causal.len(), 2);
            assert!(p.causal[0].pair && p.causal[0].pole == [0.5, 0.25], "{:?}", p.causal);
            assert!(!p.causal[1].pair && p.causal[1].pole == [0.1, 0.0]);
            assert!(p.anticausal.is_empty());
        }
        other => panic!("obf: {other:?}"),
    }
    // SS has no closed form: dense.
    let ss: KernelSpec = serde_json::from_str(WRITTEN[2]).unwrap();
    assert_eq!(ss.family_impl().device_form(&ss), DeviceForm::Dense);
}

#[test]
fn the_default_sum_is_obf_plus_tc() {
    // README and the search-space docs: absent `sums`, OBF+TC whenever both are searched.
    assert_eq!(default_sum(), ["obf", "tc"]);
}
