//! The ecg node: turns each Vm frame into twelve-lead ECGs for every electrode set at once,
//! through one lead-field matrix per anatomy and electrode grid, and streams EcgBlocks.

use std::time::Duration;

use cardiotwin_ecg::{EcgScale, ElectrodeSet, LEADS, LeadFieldMatrix};
use cardiotwin_msgs::{Anatomy, EcgBlock, ElectrodeSets, Header, VmFrame};
use cardiotwin_runtime::convert::mesh_from_anatomy;
use cardiotwin_runtime::{AppliesAt, NodeContext, NodeError, NodeProgress, NodeState, ParamSpec};
use cardiotwin_solver::Conductivity;

pub const KIND: &str = "ecg";

pub fn param_specs() -> Vec<ParamSpec> {
    vec![
        ParamSpec::string(
            "scale",
            "physical",
            AppliesAt::Restart,
            "physical (torso conductivity sigma_b) or paper (the 0.0392 factor of SM1.7)",
        ),
        ParamSpec::f64(
            "sigma_b_s_per_m",
            EcgScale::DEFAULT_SIGMA_B_S_PER_M,
            "S/m",
            (Some(0.01), Some(10.0)),
            AppliesAt::Restart,
            "torso conductivity for physical millivolts",
        ),
        ParamSpec::i64(
            "block_samples",
            100,
            "samples",
            (Some(1.0), Some(10_000.0)),
            AppliesAt::NextStep,
            "samples per EcgBlock",
        ),
    ]
}

fn sets_of(msg: &ElectrodeSets) -> Result<Vec<ElectrodeSet>, NodeError> {
    msg.sets
        .iter()
        .map(|s| {
            if s.positions_mm.len() != 30 {
                return Err(NodeError::Input {
                    what: format!("ElectrodeSets.sets[{}].positions_mm", s.id),
                    reason: format!("{} values, expected 30", s.positions_mm.len()),
                });
            }
            let mut p = [[0.0; 3]; 10];
            for (i, c) in s.positions_mm.chunks_exact(3).enumerate() {
                p[i] = [c[0], c[1], c[2]];
            }
            Ok(ElectrodeSet::new(p))
        })
        .collect()
}

/// Twelve-lead samples buffered as `[set][lead][sample]` until a block is full.
struct Blocks {
    sets: usize,
    samples: Vec<Vec<f32>>,
    t0_ms: f64,
    n: usize,
}

impl Blocks {
    fn take(&mut self, header_time_ms: f64) -> (Vec<f32>, f64, usize) {
        let mut out = Vec::with_capacity(self.sets * 12 * self.n);
        for row in &mut self.samples {
            out.append(row);
        }
        let r = (out, self.t0_ms, self.n);
        self.n = 0;
        self.t0_ms = header_time_ms;
        r
    }
}

pub fn run(ctx: &mut NodeContext) -> Result<(), NodeError> {
    let mut anatomy_sub = ctx.bus.subscriber::<Anatomy>()?;
    let mut sets_sub = ctx.bus.subscriber::<ElectrodeSets>()?;
    let mut vm_sub = ctx.bus.subscriber::<VmFrame>()?;
    let mut ecg_pub = ctx.bus.publisher::<EcgBlock>()?;
    let Some(anatomy) = ctx.wait_latched(&mut anatomy_sub)? else {
        return Ok(());
    };
    let Some(sets_msg) = ctx.wait_latched(&mut sets_sub)? else {
        return Ok(());
    };
    let mesh = mesh_from_anatomy(&anatomy).map_err(|e| NodeError::Input {
        what: "anatomy".into(),
        reason: e.to_string(),
    })?;
    let scale = match ctx.params.string("scale").as_str() {
        "physical" => EcgScale::Physical {
            sigma_b_s_per_m: ctx.params.f64("sigma_b_s_per_m"),
        },
        "paper" => EcgScale::PAPER,
        o => {
            return Err(NodeError::Input {
                what: "parameter scale".into(),
                reason: format!("{o:?}: expected physical or paper"),
            });
        }
    };
    let started = std::time::Instant::now();
    let matrix = LeadFieldMatrix::build(
        &mesh,
        &Conductivity::NIEDERER_2011,
        sets_of(&sets_msg)?,
        scale,
    )
    .map_err(|e| NodeError::Compute(e.to_string()))?;
    tracing::info!(
        sets = sets_msg.sets.len(),
        cells = mesh.len(),
        mib = matrix.memory_bytes() / (1 << 20),
        "lead fields built in {:.2} s",
        started.elapsed().as_secs_f64()
    );
    let (scale_name, factor) = match scale {
        EcgScale::Physical { sigma_b_s_per_m } => ("physical", sigma_b_s_per_m),
        EcgScale::Empirical { factor } => ("paper-0.0392", factor),
    };
    ctx.report(
        NodeState::Running,
        NodeProgress {
            message: "lead fields ready".into(),
            ..NodeProgress::default()
        },
    )?;
    let n_sets = sets_msg.sets.len();
    let mut potentials = vec![0.0f64; matrix.rows()];
    let mut blocks = Blocks {
        sets: n_sets,
        samples: vec![Vec::new(); n_sets * 12],
        t0_ms: 0.0,
        n: 0,
    };
    let block_samples = usize::try_from(ctx.params.i64("block_samples")).unwrap_or(100);
    let mut frames = 0u64;
    while !ctx.should_stop() {
        let got = vm_sub.recv_vm_with(Duration::from_millis(200), &mut |frame| {
            let vm = frame.vm_mv();
            let r = matrix
                .apply(&vm, &mut potentials)
                .and_then(|()| matrix.twelve_leads(&potentials));
            (r, frame.header.sim_time_ms, frame.final_frame)
        })?;
        let Some((leads, t_ms, last)) = got else {
            ctx.tick(NodeProgress::default, Duration::from_secs(1))?;
            continue;
        };
        let leads = leads.map_err(|e| NodeError::Compute(e.to_string()))?;
        if blocks.n == 0 {
            blocks.t0_ms = t_ms;
        }
        for (s, tl) in leads.iter().enumerate() {
            for (l, v) in tl.values().iter().enumerate() {
                blocks.samples[s * 12 + l].push(*v as f32);
            }
        }
        blocks.n += 1;
        frames += 1;
        if blocks.n >= block_samples || last {
            let (samples, t0, n) = blocks.take(t_ms);
            let mut msg = EcgBlock {
                header: Header {
                    sim_time_ms: t0,
                    ..Header::default()
                },
                sample_rate_hz: 1000.0,
                t0_ms: t0,
                n_samples: u32::try_from(n).unwrap_or(u32::MAX),
                unit: "mV".into(),
                scale: scale_name.into(),
                scale_factor: factor,
                leads: LEADS.iter().map(|l| l.name().to_string()).collect(),
                electrode_set_ids: sets_msg.sets.iter().map(|s| s.id).collect(),
                final_block: last,
                samples,
            };
            ecg_pub.publish(&mut msg)?;
        }
        if last {
            tracing::info!(
                frames,
                "last frame: ECGs of {n_sets} electrode sets streamed"
            );
            ctx.report(
                NodeState::Done,
                NodeProgress {
                    progress: 1.0,
                    sim_time_ms: t_ms,
                    ..NodeProgress::default()
                },
            )?;
            return Ok(());
        }
        ctx.tick(
            || NodeProgress {
                sim_time_ms: t_ms,
                ..NodeProgress::default()
            },
            Duration::from_millis(500),
        )?;
    }
    Ok(())
}
