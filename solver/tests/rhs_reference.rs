//! Right-hand sides against the model authors' CellML, derivative by derivative, at states
//! sampled along an action potential (vectors from `tests/reference/gen_reference.py`).
//!
//! Tolerance: the ported equations are the CellML's, so differences are rounding only,
//! amplified where currents cancel (dV/dt at rest). A derivative passes within
//! `1e-8 * max(|reference|, typical size of that derivative over the samples)`; a wrong
//! constant or term shows up at 1e-4 or more.

use cardiotwin_solver::CellType;
use cardiotwin_solver::ionic::{CellCondition, CellModel, TenTusscher2006, ToRORd};

struct Sample {
    t_ms: f64,
    state: Vec<f64>,
    derivatives: Vec<f64>,
}

fn load(name: &str) -> (Vec<String>, Vec<Sample>) {
    let path = format!("{}/tests/reference/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).expect("reference vectors");
    let json: serde_json::Value = serde_json::from_str(&text).expect("json");
    let names = json["state_names"]
        .as_array()
        .expect("names")
        .iter()
        .map(|v| v.as_str().expect("str").to_owned())
        .collect();
    let floats = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .expect("array")
            .iter()
            .map(|x| x.as_f64().expect("f64"))
            .collect()
    };
    let samples = json["samples"]
        .as_array()
        .expect("samples")
        .iter()
        .map(|s| Sample {
            t_ms: s["t_ms"].as_f64().expect("t"),
            state: floats(&s["state"]),
            derivatives: floats(&s["derivatives"]),
        })
        .collect();
    (names, samples)
}

/// `order[k]` is the index in the reference of our state `k`.
fn check<M: CellModel>(model: &M, p: &M::Params, file: &str, order: &[usize]) {
    let (names, samples) = load(file);
    assert_eq!(names.len(), M::N_STATES, "{file}: state count");
    assert_eq!(order.len(), M::N_STATES);
    let mut scale = vec![0.0f64; M::N_STATES];
    for s in &samples {
        for (k, &r) in order.iter().enumerate() {
            scale[k] = scale[k].max(s.derivatives[r].abs());
        }
    }
    let mut worst = 0.0f64;
    for s in &samples {
        let y: Vec<f64> = order.iter().map(|&r| s.state[r]).collect();
        let mut dy = vec![0.0; M::N_STATES];
        model.rhs(p, 1.0, &y, &mut dy);
        for (k, &r) in order.iter().enumerate() {
            let want = s.derivatives[r];
            let tol = 1e-8 * want.abs().max(scale[k]).max(1e-300);
            let err = (dy[k] - want).abs();
            worst = worst.max(err / tol);
            assert!(
                err <= tol,
                "{file} t = {} ms, {} ({}): ours {} vs CellML {}",
                s.t_ms,
                model.state_names()[k],
                names[r],
                dy[k],
                want
            );
        }
    }
    eprintln!(
        "{file}: {} samples, worst error {:.3} of tolerance",
        samples.len(),
        worst
    );
}

#[test]
fn tt06_epi_rhs_matches_chaste_cellml() {
    let m = TenTusscher2006;
    let p = m.params(CellType::Epi, CellCondition::Healthy);
    // Same state order as the CellML.
    let order: Vec<usize> = (0..19).collect();
    check(&m, &p, "tt06_epi.json", &order);
}

/// ToR-ORd state order: ours follows the CellML's, mapped by name to be safe.
fn torord_order(file: &str) -> Vec<usize> {
    let (names, _) = load(file);
    ToRORd
        .state_names()
        .iter()
        .map(|ours| {
            names
                .iter()
                .position(|n| n.rsplit('.').next() == Some(*ours))
                .unwrap_or_else(|| panic!("{file}: no CellML state named {ours}"))
        })
        .collect()
}

#[test]
fn torord_rhs_matches_authors_cellml_for_each_cell_type() {
    let m = ToRORd;
    for (ty, file) in [
        (CellType::Endo, "torord_endo.json"),
        (CellType::Epi, "torord_epi.json"),
        (CellType::Mid, "torord_mid.json"),
    ] {
        let p = m.params(ty, CellCondition::Healthy);
        check(&m, &p, file, &torord_order(file));
    }
}

/// Ischemia (ko 8.5 mM, IKATP 0.07, INa and ICaL x0.75) against the CellML with those
/// constants overridden in the generator.
#[test]
fn torord_ischemia_rhs_matches_cellml_with_table2_overrides() {
    let m = ToRORd;
    let p = m.params(CellType::Endo, CellCondition::Ischemia);
    let file = "torord_endo_ischemia.json";
    check(&m, &p, file, &torord_order(file));
}

/// Infarct core (supplement Table 2) on a mid cell. The generator cannot scale tau_relp alone
/// (it is a piecewise expression in the CellML), so that one multiplier is set back to 1 here
/// and the rest are checked.
#[test]
fn torord_infarct_rhs_matches_cellml_with_table2_overrides() {
    let m = ToRORd;
    let mut p = m.params(CellType::Mid, CellCondition::Infarct);
    p.tau_relp_scale = 1.0;
    let file = "torord_mid_infarct.json";
    check(&m, &p, file, &torord_order(file));
}
