//! The vectorised block step (`CellModel::step_block`, the tissue loop) against the per-cell
//! tabulated step (`step_with`), for ten Tusscher and ToR-ORd: mixed cell types and IKs
//! scalings in one block, a partial last block, through an action potential. Both run the
//! same floating-point operations in the same order (no FMA, no reassociation), so the states
//! must agree bit for bit, whichever instruction set the block step picked at run time.

use cardiotwin_solver::CellType;
use cardiotwin_solver::ionic::{CellCondition, CellModel, LANES, TenTusscher2006, ToRORd};

fn check<M: CellModel>(model: &M, stim_amp: f64) {
    let dt = 0.02;
    let table = model.table(dt);
    let n_s = M::N_STATES;
    let keys = [
        (CellType::Endo, CellCondition::Healthy),
        (CellType::Mid, CellCondition::Healthy),
        (CellType::Epi, CellCondition::Healthy),
        (CellType::Endo, CellCondition::Ischemia),
        (CellType::Epi, CellCondition::BorderZone),
    ];
    let params: Vec<M::Params> = keys.iter().map(|&(t, s)| model.params(t, s)).collect();
    // A full block and a partial one.
    for n in [LANES, 13] {
        let param_index: Vec<u8> = (0..n).map(|c| (c * 7 % keys.len()) as u8).collect();
        let iks: Vec<f32> = (0..n).map(|c| 0.5 + c as f32 / n as f32).collect();
        // Per-cell reference states, and the block layout.
        let mut cells: Vec<Vec<f64>> = (0..n)
            .map(|c| {
                let mut y = vec![0.0; n_s];
                model.initial_state(&params[param_index[c] as usize], &mut y);
                y
            })
            .collect();
        let mut v: Vec<f64> = cells.iter().map(|y| y[0]).collect();
        let mut block = vec![0.0; (n_s - 1) * LANES];
        for (c, y) in cells.iter().enumerate() {
            for s in 1..n_s {
                block[(s - 1) * LANES + c] = y[s];
            }
        }
        let mut v_max = vec![f64::MIN; n];
        for k in 0..20_000 {
            // Stimulate cells at staggered times so lanes sit at different voltages.
            let stim: Vec<f64> = (0..n)
                .map(|c| {
                    let on = 10 * c..10 * c + 50;
                    if on.contains(&k) { stim_amp } else { 0.0 }
                })
                .collect();
            for (c, y) in cells.iter_mut().enumerate() {
                let p = &params[param_index[c] as usize];
                model.step_with(&table, p, f64::from(iks[c]), y, stim[c], dt);
            }
            model.step_block(
                &table,
                &params,
                &param_index,
                &iks,
                &mut v,
                &stim,
                &mut block,
                dt,
            );
            for (m, x) in v_max.iter_mut().zip(&v) {
                *m = m.max(*x);
            }
            if k % 97 == 0 || k == 19_999 {
                for (c, y) in cells.iter().enumerate() {
                    assert_eq!(v[c].to_bits(), y[0].to_bits(), "n {n} step {k} cell {c}: V");
                    for s in 1..n_s {
                        let b = block[(s - 1) * LANES + c];
                        assert_eq!(
                            b.to_bits(),
                            y[s].to_bits(),
                            "n {n} step {k} cell {c}: {} {b} vs {}",
                            model.state_names()[s],
                            y[s]
                        );
                    }
                }
            }
        }
        // Every cell fired an action potential and stayed finite.
        assert!(v_max.iter().all(|&m| m > 0.0), "{v_max:?}");
        assert!(v.iter().all(|x| x.is_finite()));
    }
}

#[test]
fn tt06_block_step_is_bitwise_the_per_cell_step() {
    check(&TenTusscher2006, 52.0);
}

#[test]
fn torord_block_step_is_bitwise_the_per_cell_step() {
    check(&ToRORd, 53.0);
}
