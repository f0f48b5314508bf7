//! A monodomain simulation whose state lives on the GPU.

use std::collections::HashMap;

use cardiotwin_solver::monodomain::{check_setup, classify_cells, explicit_substeps, reconfigure};
use cardiotwin_solver::{
    BackendKind, CellCondition, CellModelKind, CellType, Conductivity, DiffusionOperator,
    DiffusionScheme, MonodomainConfig, SolverError, Stimulus, TissueSolver, VoxelMesh,
};
use wgpu::util::DeviceExt;

use crate::device::GpuDevice;
use crate::model::{
    DeviceModel, FRAMEWORK_ROWS, ROW_ACT, ROW_DEPOL, ROW_DV, ROW_IKS, ROW_REP, ROW_V, ROW_V_LO,
    ROW_VMIN, ROW_VPEAK, ROW_VPREV,
};

/// Threads per workgroup of the per-cell kernels (the shaders' `WORKGROUP`).
const WORKGROUP: u32 = 64;
/// Threads per workgroup of the lead-field product, and the cells each sums.
const ECG_THREADS: u32 = 256;
const ECG_CELLS_PER_THREAD: u32 = 16;
/// Cells one workgroup of the lead-field product sums.
const ECG_CELLS_PER_GROUP: u32 = ECG_THREADS * ECG_CELLS_PER_THREAD;
/// Bytes between two steps' uniforms (the largest offset alignment any device asks for).
const STEP_STRIDE: u64 = 256;
/// Size of one step's uniform (`struct Step`).
const STEP_BYTES: u64 = 32;
/// Explicit diffusion substeps a step may take before the set-up is refused.
const MAX_SUBSTEPS: u64 = 1000;

/// Choices a test or a benchmark may change; the defaults are what a run uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpuOptions {
    /// Steps recorded into one submission.
    pub steps_per_submit: u32,
    /// hi + lo storage for V and the concentrations; off stores them as plain f32 (for the
    /// precision evidence only).
    pub compensated: bool,
    /// Caps the bytes of one storage binding below the device's limit (tests use it to
    /// exercise a state split over several bindings on a small mesh).
    pub max_binding_bytes: Option<u64>,
    /// Caps the workgroups per dispatch dimension below the device's limit (tests use it to
    /// exercise the two-dimensional dispatch that meshes past 4.2 million cells need).
    pub max_workgroups_per_dimension: Option<u32>,
}

impl Default for GpuOptions {
    fn default() -> Self {
        Self {
            steps_per_submit: 64,
            compensated: true,
            max_binding_bytes: None,
            max_workgroups_per_dimension: None,
        }
    }
}

/// The lead-field matrix on the device, split into chunks of rows that fit a binding.
#[derive(Debug)]
struct LeadFieldChunk {
    rows: u32,
    bind: wgpu::BindGroup,
    partials: wgpu::Buffer,
}

#[derive(Debug)]
struct Pipelines {
    ode: wgpu::ComputePipeline,
    spmv: wgpu::ComputePipeline,
    update: wgpu::ComputePipeline,
    update_track: wgpu::ComputePipeline,
    ecg: wgpu::ComputePipeline,
    ecg_layout: wgpu::BindGroupLayout,
    spmv_layout: wgpu::BindGroupLayout,
}

/// A running monodomain simulation on the GPU: the same equations as the CPU
/// [`cardiotwin_solver::Simulation`], explicit diffusion (substeps as needed).
#[derive(Debug)]
pub struct GpuSimulation {
    gpu: GpuDevice,
    config: MonodomainConfig,
    kind: CellModelKind,
    options: GpuOptions,
    n: u32,
    model: DeviceModel,
    keys: Vec<(CellType, CellCondition)>,
    param_index: Vec<u8>,
    stimuli: Vec<Stimulus>,
    /// Stimulus indices of each stimulus group (group 0: none).
    groups: Vec<Vec<usize>>,
    substeps: u64,
    rows_per_buffer: u32,
    fields: Vec<wgpu::Buffer>,
    fields_bind: wgpu::BindGroup,
    step_buf: wgpu::Buffer,
    step_binds: Vec<wgpu::BindGroup>,
    amps_buf: wgpu::Buffer,
    ode_bind: wgpu::BindGroup,
    spmv_bind: wgpu::BindGroup,
    update_bind: wgpu::BindGroup,
    bad_buf: wgpu::Buffer,
    pipes: Pipelines,
    dispatch: (u32, u32),
    lead_field: Vec<LeadFieldChunk>,
    /// The host's copy of the field store while it is newer than the device's (before the
    /// first step, after `set_cell_state`); uploaded before the next step.
    host: Option<Vec<f32>>,
    activation: Vec<f32>,
    repolarisation: Vec<f32>,
    steps: u64,
}

fn device_err(what: &str, e: impl std::fmt::Display) -> SolverError {
    SolverError::Device(format!("{what}: {e}"))
}

fn storage_entry(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

/// Stimulus groups: cells hit by the same set of stimuli share one amplitude per step.
fn stimulus_groups(n: usize, stimuli: &[Stimulus]) -> (Vec<Vec<usize>>, Vec<u32>) {
    let mut sets: HashMap<u32, Vec<usize>> = HashMap::new();
    for (i, s) in stimuli.iter().enumerate() {
        for &c in &s.cells {
            let set = sets.entry(c).or_default();
            if set.last() != Some(&i) {
                set.push(i);
            }
        }
    }
    let mut groups: Vec<Vec<usize>> = vec![Vec::new()];
    let mut ids: HashMap<Vec<usize>, u32> = HashMap::new();
    let mut of_cell = vec![0u32; n];
    let mut cells: Vec<_> = sets.into_iter().collect();
    cells.sort_unstable();
    for (c, set) in cells {
        let id = *ids.entry(set.clone()).or_insert_with(|| {
            groups.push(set);
            (groups.len() - 1) as u32
        });
        of_cell[c as usize] = id;
    }
    (groups, of_cell)
}

/// f64 as hi + lo f32 words.
fn split(x: f64) -> (f32, f32) {
    let hi = x as f32;
    (hi, (x - f64::from(hi)) as f32)
}

/// How the field store sits on the device: rows of `n` values, as many rows per storage
/// binding as a binding allows, and the workgroup grid of one dispatch.
struct StoreLayout {
    rows_per_buffer: u32,
    n_buffers: u32,
    row_bytes: u64,
    dispatch: (u32, u32),
}

fn store_layout(
    gpu: &GpuDevice,
    n: u32,
    model: &DeviceModel,
    options: &GpuOptions,
) -> Result<StoreLayout, SolverError> {
    let limits = &gpu.limits;
    let row_bytes = u64::from(n) * 4;
    let max_binding = binding_limit(limits, options);
    let rows_per_buffer = u32::try_from((max_binding / row_bytes).min(u64::from(model.total_rows)))
        .unwrap_or(model.total_rows);
    if rows_per_buffer == 0 {
        return Err(SolverError::Device(format!(
            "{}: one state row of {n} cells ({row_bytes} bytes) exceeds the storage binding limit of {max_binding} bytes",
            gpu.info.name
        )));
    }
    let n_buffers = model.total_rows.div_ceil(rows_per_buffer);
    // The ODE kernel binds the store plus three buffers.
    let max_storage = limits.max_storage_buffers_per_shader_stage;
    if n_buffers + 3 > max_storage {
        return Err(SolverError::Device(format!(
            "{}: the state of {n} cells needs {n_buffers} storage bindings of at most {max_binding} bytes, plus 3; the device allows {max_storage} per shader stage",
            gpu.info.name
        )));
    }
    let groups_total = n.div_ceil(WORKGROUP);
    let max_groups = limits
        .max_compute_workgroups_per_dimension
        .min(options.max_workgroups_per_dimension.unwrap_or(u32::MAX))
        .max(1);
    let gx = groups_total.min(max_groups);
    let gy = groups_total.div_ceil(gx);
    if gy > max_groups {
        return Err(SolverError::Device(format!(
            "{}: {n} cells need {gy} rows of {gx} workgroups, over the device's limit",
            gpu.info.name
        )));
    }
    Ok(StoreLayout {
        rows_per_buffer,
        n_buffers,
        row_bytes,
        dispatch: (gx, gy),
    })
}

/// The solver's WGSL: a header with this mesh's sizes and the store's accessors, the kernels,
/// the cell model.
fn shader_source(n: u32, store: &StoreLayout, model: &DeviceModel) -> String {
    let StoreLayout {
        rows_per_buffer,
        n_buffers,
        dispatch: (gx, _),
        ..
    } = *store;
    let ecg_groups = n.div_ceil(ECG_CELLS_PER_GROUP);
    let (t_rows, t_cols, t_vmin, t_per_mv, t_values) = &model.table;
    let param_base = t_values.len();

    let mut header = format!(
        "const NCELLS: u32 = {n}u;\nconst RPB: u32 = {rows_per_buffer}u;\n\
         const WORKGROUP: u32 = {WORKGROUP}u;\nconst ECG_THREADS: u32 = {ECG_THREADS}u;\n\
         const ECG_CELLS_PER_THREAD: u32 = {ECG_CELLS_PER_THREAD}u;\n\
         const ROW_STRIDE: u32 = {}u;\nconst ECG_GROUPS: u32 = {ecg_groups}u;\n\
         const TABLE_ROWS: u32 = {t_rows}u;\nconst TABLE_COLS: u32 = {t_cols}u;\n\
         const TABLE_VMIN_MV: f32 = {t_vmin:?};\nconst TABLE_ROWS_PER_MV: f32 = {t_per_mv:?};\n\
         const PARAM_BASE: u32 = {param_base}u;\nconst NPARAMS: u32 = {}u;\n",
        gx * WORKGROUP,
        model.nparams
    );
    for b in 0..n_buffers {
        header += &format!("@group(0) @binding({b}) var<storage, read_write> f{b}: array<f32>;\n");
    }
    let arms = |body: &dyn Fn(u32) -> String| -> String {
        let mut s = String::new();
        for b in 0..n_buffers - 1 {
            s += &format!("case {b}u: {{ {} }}\n", body(b));
        }
        s += &format!("default: {{ {} }}\n", body(n_buffers - 1));
        s
    };
    header += &format!(
        "fn ld(r: u32, c: u32) -> f32 {{\n let i = (r % RPB) * NCELLS + c;\n switch r / RPB {{\n{}}}\n}}\n",
        arms(&|b| format!("return f{b}[i];"))
    );
    header += &format!(
        "fn st(r: u32, c: u32, x: f32) {{\n let i = (r % RPB) * NCELLS + c;\n switch r / RPB {{\n{}}}\n}}\n",
        arms(&|b| format!("f{b}[i] = x;"))
    );
    header += &model.row_constants();
    format!(
        "{header}\n{}\n{}",
        include_str!("shaders/kernels.wgsl"),
        model.source
    )
}

/// The bind group layouts the kernels share: group 0 the store, group 1 the step; and the
/// ODE and update kernels' own (the SpMV's and ECG's live in [`Pipelines`]).
struct Layouts {
    fields: wgpu::BindGroupLayout,
    step: wgpu::BindGroupLayout,
    ode: wgpu::BindGroupLayout,
    update: wgpu::BindGroupLayout,
}

fn build_pipelines(
    gpu: &GpuDevice,
    module: &wgpu::ShaderModule,
    n_buffers: u32,
) -> Result<(Layouts, Pipelines), SolverError> {
    let device = &gpu.device;
    let fields_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("fields"),
        entries: &(0..n_buffers)
            .map(|b| storage_entry(b, false))
            .collect::<Vec<_>>(),
    });
    let step_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("step"),
        entries: &[wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        }],
    });
    let own = |label, entries: &[wgpu::BindGroupLayoutEntry]| {
        device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some(label),
            entries,
        })
    };
    let ode_layout = own(
        "ode",
        &[
            storage_entry(0, true),
            storage_entry(1, true),
            storage_entry(7, true),
        ],
    );
    let spmv_layout = own("spmv", &[storage_entry(2, true), storage_entry(3, true)]);
    let update_layout = own("update", &[storage_entry(4, false)]);
    let ecg_layout = own("ecg", &[storage_entry(5, true), storage_entry(6, false)]);
    let pipeline = |entry: &str, own: &wgpu::BindGroupLayout, track: bool| {
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(entry),
            bind_group_layouts: &[Some(&fields_layout), Some(&step_layout), Some(own)],
            immediate_size: 0,
        });
        let constants: &[(&str, f64)] = if entry == "update_main" {
            if track {
                &[("TRACK", 1.0)]
            } else {
                &[("TRACK", 0.0)]
            }
        } else {
            &[]
        };
        device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: Some(&layout),
            module,
            entry_point: Some(entry),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants,
                ..Default::default()
            },
            cache: None,
        })
    };
    let pipes = gpu.scoped("building the solver's pipelines", || Pipelines {
        ode: pipeline("ode_main", &ode_layout, false),
        spmv: pipeline("spmv_main", &spmv_layout, false),
        update: pipeline("update_main", &update_layout, false),
        update_track: pipeline("update_main", &update_layout, true),
        ecg: pipeline("ecg_main", &ecg_layout, false),
        ecg_layout: ecg_layout.clone(),
        spmv_layout: spmv_layout.clone(),
    })?;

    Ok((
        Layouts {
            fields: fields_layout,
            step: step_layout,
            ode: ode_layout,
            update: update_layout,
        },
        pipes,
    ))
}

/// The device buffers and bind groups of the store, the steps, the constants and the flags.
struct Buffers {
    fields: Vec<wgpu::Buffer>,
    fields_bind: wgpu::BindGroup,
    step_buf: wgpu::Buffer,
    step_binds: Vec<wgpu::BindGroup>,
    amps_buf: wgpu::Buffer,
    ode_bind: wgpu::BindGroup,
    update_bind: wgpu::BindGroup,
    bad_buf: wgpu::Buffer,
}

fn allocate_buffers(
    gpu: &GpuDevice,
    layouts: &Layouts,
    store: &StoreLayout,
    model: &DeviceModel,
    options: &GpuOptions,
    n_groups: usize,
    cell_info: &[u32],
) -> Result<Buffers, SolverError> {
    let device = &gpu.device;
    let StoreLayout {
        rows_per_buffer,
        n_buffers,
        row_bytes,
        ..
    } = *store;
    let t_values = &model.table.4;
    gpu.scoped("allocating the solver's buffers", || {
        let usage = wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST;
        let fields: Vec<wgpu::Buffer> = (0..n_buffers)
            .map(|b| {
                let rows = rows_per_buffer.min(model.total_rows - b * rows_per_buffer);
                device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("fields"),
                    size: u64::from(rows) * row_bytes,
                    usage,
                    mapped_at_creation: false,
                })
            })
            .collect();
        let fields_bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("fields"),
            layout: &layouts.fields,
            entries: &fields
                .iter()
                .enumerate()
                .map(|(b, buf)| wgpu::BindGroupEntry {
                    binding: b as u32,
                    resource: buf.as_entire_binding(),
                })
                .collect::<Vec<_>>(),
        });
        let slots = u64::from(options.steps_per_submit);
        let step_buf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("steps"),
            size: slots * STEP_STRIDE,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let step_binds = (0..slots)
            .map(|k| {
                device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("step"),
                    layout: &layouts.step,
                    entries: &[wgpu::BindGroupEntry {
                        binding: 0,
                        resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                            buffer: &step_buf,
                            offset: k * STEP_STRIDE,
                            size: wgpu::BufferSize::new(STEP_BYTES),
                        }),
                    }],
                })
            })
            .collect();
        let mut cst: Vec<f32> = t_values.clone();
        cst.extend_from_slice(&model.params);
        let cst_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("tables and parameters"),
            contents: bytemuck::cast_slice(&cst),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let amps_buf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("stimulus amplitudes"),
            size: slots * n_groups as u64 * 4,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let info_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("cell info"),
            contents: bytemuck::cast_slice(cell_info),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let ode_bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("ode"),
            layout: &layouts.ode,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: cst_buf.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: amps_buf.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 7,
                    resource: info_buf.as_entire_binding(),
                },
            ],
        });
        let bad_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("non-finite cell"),
            contents: bytemuck::bytes_of(&u32::MAX),
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
        });
        let update_bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("update"),
            layout: &layouts.update,
            entries: &[wgpu::BindGroupEntry {
                binding: 4,
                resource: bad_buf.as_entire_binding(),
            }],
        });
        Buffers {
            fields,
            fields_bind,
            step_buf,
            step_binds,
            amps_buf,
            ode_bind,
            update_bind,
            bad_buf,
        }
    })
}

impl GpuSimulation {
    pub fn new(
        mesh: &VoxelMesh,
        model: CellModelKind,
        config: MonodomainConfig,
        stimuli: Vec<Stimulus>,
    ) -> Result<Self, SolverError> {
        Self::with_options(mesh, model, config, stimuli, GpuOptions::default())
    }

    pub fn with_options(
        mesh: &VoxelMesh,
        kind: CellModelKind,
        config: MonodomainConfig,
        stimuli: Vec<Stimulus>,
        options: GpuOptions,
    ) -> Result<Self, SolverError> {
        check_setup(mesh, kind, &config, &stimuli)?;
        if options.steps_per_submit == 0 {
            return Err(SolverError::Parameter {
                name: "steps_per_submit",
                value: 0.0,
                expected: ">= 1",
            });
        }
        let n = u32::try_from(mesh.len()).map_err(|_| SolverError::Parameter {
            name: "cells",
            value: mesh.len() as f64,
            expected: "< 2^32 on the GPU",
        })?;
        let gpu = GpuDevice::open()?;
        let op = DiffusionOperator::new(
            mesh,
            &config.conductivity,
            config.chi_per_mm,
            config.cm_uf_per_cm2,
        )?;
        let substeps = gpu_substeps(&config, &op)?;
        if config.diffusion == DiffusionScheme::Implicit {
            tracing::info!(
                "implicit diffusion asked for: the GPU has no implicit solver, so {substeps} explicit substeps per step"
            );
        }
        let (keys, param_index) = classify_cells(mesh, config.stage);
        let model = DeviceModel::new(kind, &keys, config.dt_ms);
        let (groups, group_of_cell) = stimulus_groups(mesh.len(), &stimuli);
        if groups.len() >= 1 << 24 {
            return Err(SolverError::Parameter {
                name: "stimuli",
                value: groups.len() as f64,
                expected: "fewer than 2^24 distinct sets of stimulated cells",
            });
        }
        // Per cell: its parameter set in the low byte, its stimulus group above.
        let cell_info: Vec<u32> = param_index
            .iter()
            .zip(&group_of_cell)
            .map(|(&p, &g)| u32::from(p) | (g << 8))
            .collect();
        let store = store_layout(&gpu, n, &model, &options)?;
        let source = shader_source(n, &store, &model);
        let device = &gpu.device;
        let module = gpu.scoped("compiling the solver's shaders", || {
            device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(kind.name()),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            })
        })?;
        let (layouts, pipes) = build_pipelines(&gpu, &module, store.n_buffers)?;
        let Buffers {
            fields,
            fields_bind,
            step_buf,
            step_binds,
            amps_buf,
            ode_bind,
            update_bind,
            bad_buf,
        } = allocate_buffers(
            &gpu,
            &layouts,
            &store,
            &model,
            &options,
            groups.len(),
            &cell_info,
        )?;
        let spmv_bind = operator_bind(&gpu, &pipes.spmv_layout, &op)?;

        // Initial state on the host, uploaded before the first step.
        let total = model.total_rows as usize;
        let nu = n as usize;
        let mut host = vec![0.0f32; total * nu];
        for c in 0..nu {
            let y = &model.initial[param_index[c] as usize];
            write_cell(&mut host, nu, &model, c, y);
            host[ROW_IKS as usize * nu + c] = mesh.iks_scale[c];
        }
        let mut sim = Self {
            gpu,
            config,
            kind,
            options,
            n,
            model,
            keys,
            param_index,
            stimuli,
            groups,
            substeps,
            rows_per_buffer: store.rows_per_buffer,
            fields,
            fields_bind,
            step_buf,
            step_binds,
            amps_buf,
            ode_bind,
            spmv_bind,
            update_bind,
            bad_buf,
            pipes,
            dispatch: store.dispatch,
            lead_field: Vec::new(),
            host: Some(host),
            activation: vec![f32::NAN; nu],
            repolarisation: vec![f32::NAN; nu],
            steps: 0,
        };
        sim.reset_tracking();
        Ok(sim)
    }

    /// Activation tracking restarted from the current V (at start and after a state is set).
    fn reset_tracking(&mut self) {
        let nu = self.n as usize;
        if let Some(host) = self.host.as_mut() {
            for c in 0..nu {
                let v = host[ROW_V as usize * nu + c];
                host[ROW_VPREV as usize * nu + c] = v;
                host[ROW_VMIN as usize * nu + c] = v;
                host[ROW_VPEAK as usize * nu + c] = v;
                host[ROW_DEPOL as usize * nu + c] = 0.0;
                host[ROW_ACT as usize * nu + c] = f32::NAN;
                host[ROW_REP as usize * nu + c] = f32::NAN;
                host[ROW_DV as usize * nu + c] = 0.0;
            }
        }
    }

    /// The adapter it runs on, in one line.
    pub fn adapter(&self) -> String {
        self.gpu.describe()
    }

    /// Explicit diffusion substeps per time step.
    pub fn diffusion_substeps(&self) -> u64 {
        self.substeps
    }

    /// Storage bindings the state is split over.
    pub fn state_bindings(&self) -> usize {
        self.fields.len()
    }

    /// Bytes of cell state each step reads and writes, per cell: every row once each way in
    /// the cell-model kernel, V and the diffusion rate in each substep's two kernels, the
    /// tracking rows once (an estimate of traffic, for bandwidth figures; neighbours' V in
    /// the sparse product are assumed cached).
    pub fn state_bytes_per_cell_step(&self) -> f64 {
        // The model's rows, V (hi, lo) and the IKs multiplier, and the cell's info word.
        let ode = 2.0 * 4.0 * f64::from(self.model.total_rows - FRAMEWORK_ROWS + 3) + 4.0;
        let per_substep = 4.0 * (2.0 + 1.0) + 4.0 * (1.0 + 2.0 + 2.0);
        let track = 4.0 * 2.0 * 4.0;
        ode + self.substeps as f64 * per_substep + track
    }

    fn upload_if_dirty(&mut self) -> Result<(), SolverError> {
        let Some(host) = self.host.take() else {
            return Ok(());
        };
        let nu = self.n as usize;
        let per = self.rows_per_buffer as usize * nu;
        for (b, buf) in self.fields.iter().enumerate() {
            let end = ((b + 1) * per).min(host.len());
            self.gpu
                .queue
                .write_buffer(buf, 0, bytemuck::cast_slice(&host[b * per..end]));
        }
        self.gpu
            .queue
            .write_buffer(&self.bad_buf, 0, bytemuck::bytes_of(&u32::MAX));
        self.gpu.check()
    }

    /// Copies `len` bytes at `offset` of `src` back to the host.
    fn read_back(&self, src: &wgpu::Buffer, offset: u64, len: u64) -> Result<Vec<u8>, SolverError> {
        let staging = self.gpu.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("read back"),
            size: len,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = self
            .gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
        enc.copy_buffer_to_buffer(src, offset, &staging, 0, len);
        self.gpu.queue.submit([enc.finish()]);
        let slice = staging.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.gpu.wait()?;
        rx.recv()
            .map_err(|e| device_err("reading back", e))?
            .map_err(|e| device_err("reading back", e))?;
        let bytes = slice
            .get_mapped_range()
            .map_err(|e| device_err("reading back", e))?
            .to_vec();
        staging.unmap();
        Ok(bytes)
    }

    /// One row of the store (n values).
    fn read_row(&self, row: u32) -> Result<Vec<f32>, SolverError> {
        let nu = self.n as usize;
        if let Some(host) = &self.host {
            return Ok(host[row as usize * nu..(row as usize + 1) * nu].to_vec());
        }
        let b = (row / self.rows_per_buffer) as usize;
        let r = u64::from(row % self.rows_per_buffer);
        let bytes = self.read_back(
            &self.fields[b],
            r * u64::from(self.n) * 4,
            u64::from(self.n) * 4,
        )?;
        Ok(bytemuck::pod_collect_to_vec(&bytes))
    }

    /// A copy of the device's whole store.
    fn fetch_store(&self) -> Result<Vec<f32>, SolverError> {
        let mut all = Vec::with_capacity(self.model.total_rows as usize * self.n as usize);
        for buf in &self.fields {
            let bytes = self.read_back(buf, 0, buf.size())?;
            all.extend(bytemuck::pod_collect_to_vec::<u8, f32>(&bytes));
        }
        Ok(all)
    }

    /// The whole store on the host, to be changed there: from the device unless the host's
    /// copy is already newer; uploaded again before the next step.
    fn download(&mut self) -> Result<&mut Vec<f32>, SolverError> {
        if self.host.is_none() {
            self.host = Some(self.fetch_store()?);
        }
        self.host
            .as_mut()
            .ok_or_else(|| SolverError::Device("field store missing".into()))
    }

    /// Full state of cell `c` (V first), for inspection and tests. Reads the store without
    /// taking it over, so the next step uploads nothing.
    pub fn cell_state(&mut self, c: usize, y: &mut [f64]) -> Result<(), SolverError> {
        let nu = self.n as usize;
        let fetched;
        let host = match &self.host {
            Some(h) => h,
            None => {
                fetched = self.fetch_store()?;
                &fetched
            }
        };
        for (s, (r, comp)) in self.model.rows.iter().enumerate() {
            let hi = f64::from(host[*r as usize * nu + c]);
            let lo = if *comp {
                f64::from(host[(*r as usize + 1) * nu + c])
            } else {
                0.0
            };
            y[s] = hi + lo;
        }
        Ok(())
    }

    /// `-A V` (mV/ms) on the device for the field `v_mv`: the diffusion operator alone, for
    /// checking it against the CPU's. Leaves the simulation's V as `v_mv`.
    pub fn diffusion_rate(&mut self, v_mv: &[f32]) -> Result<Vec<f32>, SolverError> {
        let nu = self.n as usize;
        if v_mv.len() != nu {
            return Err(SolverError::StateLength {
                got: v_mv.len(),
                expected: nu,
            });
        }
        let host = self.download()?;
        host[ROW_V as usize * nu..(ROW_V as usize + 1) * nu].copy_from_slice(v_mv);
        host[ROW_V_LO as usize * nu..(ROW_V_LO as usize + 1) * nu].fill(0.0);
        self.upload_if_dirty()?;
        self.write_steps(0, 1);
        let mut enc = self
            .gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
            pass.set_bind_group(0, &self.fields_bind, &[]);
            pass.set_bind_group(1, &self.step_binds[0], &[]);
            pass.set_pipeline(&self.pipes.spmv);
            pass.set_bind_group(2, &self.spmv_bind, &[]);
            pass.dispatch_workgroups(self.dispatch.0, self.dispatch.1, 1);
        }
        self.gpu.queue.submit([enc.finish()]);
        self.read_row(ROW_DV)
    }

    /// Fills the uniforms and stimulus amplitudes of the next `count` steps from step
    /// `first` on.
    fn write_steps(&self, first: u64, count: u32) {
        let dt = self.config.dt_ms;
        let g = self.groups.len();
        let mut uniforms = vec![0u8; count as usize * STEP_STRIDE as usize];
        let mut amps = vec![0.0f32; count as usize * g];
        for k in 0..count as usize {
            let t0 = (first + k as u64) as f64 * dt;
            let per_stim: Vec<f64> = self
                .stimuli
                .iter()
                .map(|s| s.mean_amplitude(t0, dt))
                .collect();
            for (gi, set) in self.groups.iter().enumerate().skip(1) {
                amps[k * g + gi] = set.iter().map(|&i| per_stim[i]).sum::<f64>() as f32;
            }
            let words: [u32; 8] = [
                (t0 as f32).to_bits(),
                (dt as f32).to_bits(),
                ((dt / self.substeps as f64) as f32).to_bits(),
                (k * g) as u32,
                (self.config.activation_threshold_mv as f32).to_bits(),
                u32::from(self.options.compensated),
                1.0f32.to_bits(),
                0,
            ];
            let at = k * STEP_STRIDE as usize;
            uniforms[at..at + STEP_BYTES as usize].copy_from_slice(bytemuck::cast_slice(&words));
        }
        self.gpu.queue.write_buffer(&self.step_buf, 0, &uniforms);
        self.gpu
            .queue
            .write_buffer(&self.amps_buf, 0, bytemuck::cast_slice(&amps));
    }

    /// Runs `count` steps in one submission.
    fn run_steps(&mut self, count: u32) -> Result<(), SolverError> {
        self.upload_if_dirty()?;
        self.write_steps(self.steps, count);
        let (gx, gy) = self.dispatch;
        let mut enc = self
            .gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
            pass.set_bind_group(0, &self.fields_bind, &[]);
            for k in 0..count as usize {
                pass.set_bind_group(1, &self.step_binds[k], &[]);
                pass.set_pipeline(&self.pipes.ode);
                pass.set_bind_group(2, &self.ode_bind, &[]);
                pass.dispatch_workgroups(gx, gy, 1);
                for s in 0..self.substeps {
                    pass.set_pipeline(&self.pipes.spmv);
                    pass.set_bind_group(2, &self.spmv_bind, &[]);
                    pass.dispatch_workgroups(gx, gy, 1);
                    pass.set_pipeline(if s + 1 == self.substeps {
                        &self.pipes.update_track
                    } else {
                        &self.pipes.update
                    });
                    pass.set_bind_group(2, &self.update_bind, &[]);
                    pass.dispatch_workgroups(gx, gy, 1);
                }
            }
        }
        self.gpu.queue.submit([enc.finish()]);
        self.steps += u64::from(count);
        self.gpu.check()
    }

    /// The lowest cell whose V went non-finite, if any, as the CPU reports it.
    fn check_finite(&self) -> Result<(), SolverError> {
        let bytes = self.read_back(&self.bad_buf, 0, 4)?;
        let cell = bytemuck::pod_read_unaligned::<u32>(&bytes);
        if cell != u32::MAX {
            return Err(SolverError::NonFinite {
                cell: cell as usize,
                time_ms: self.time_ms(),
            });
        }
        Ok(())
    }

    /// Puts the lead-field matrix (`rows` rows of `len()` weights, row-major, as
    /// `LeadFieldMatrix::weights`) on the device for [`Self::lead_field_potentials`].
    pub fn upload_lead_field(&mut self, weights: &[f32], rows: usize) -> Result<(), SolverError> {
        let nu = self.n as usize;
        if weights.len() != rows * nu {
            return Err(SolverError::StateLength {
                got: weights.len(),
                expected: rows * nu,
            });
        }
        let limits = &self.gpu.limits;
        let row_bytes = nu as u64 * 4;
        let max_binding = binding_limit(limits, &self.options);
        let rows_fit = max_binding / row_bytes;
        if rows_fit == 0 {
            return Err(SolverError::Device(format!(
                "a lead-field row of {nu} cells exceeds the binding limit of {max_binding} bytes"
            )));
        }
        let per_chunk = rows_fit.min(rows as u64).max(1) as usize;
        let ecg_groups = self.n.div_ceil(ECG_CELLS_PER_GROUP) as u64;
        let device = &self.gpu.device;
        let layout = &self.pipes.ecg_layout;
        let chunks = self.gpu.scoped("uploading the lead field", || {
            weights
                .chunks(per_chunk * nu)
                .map(|w| {
                    let chunk_rows = (w.len() / nu) as u32;
                    let buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                        label: Some("lead field"),
                        contents: bytemuck::cast_slice(w),
                        usage: wgpu::BufferUsages::STORAGE,
                    });
                    let partials = device.create_buffer(&wgpu::BufferDescriptor {
                        label: Some("lead-field partial sums"),
                        size: u64::from(chunk_rows) * ecg_groups * 4,
                        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
                        mapped_at_creation: false,
                    });
                    let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
                        label: Some("ecg"),
                        layout,
                        entries: &[
                            wgpu::BindGroupEntry {
                                binding: 5,
                                resource: buf.as_entire_binding(),
                            },
                            wgpu::BindGroupEntry {
                                binding: 6,
                                resource: partials.as_entire_binding(),
                            },
                        ],
                    });
                    LeadFieldChunk {
                        rows: chunk_rows,
                        bind,
                        partials,
                    }
                })
                .collect::<Vec<_>>()
        })?;
        self.lead_field = chunks;
        Ok(())
    }

    /// `phi = W V` for the uploaded lead field at the current V: one potential per row.
    pub fn lead_field_potentials(&mut self, out: &mut [f64]) -> Result<(), SolverError> {
        let rows: usize = self.lead_field.iter().map(|c| c.rows as usize).sum();
        if rows == 0 {
            return Err(SolverError::Device("no lead field uploaded".into()));
        }
        if out.len() != rows {
            return Err(SolverError::StateLength {
                got: out.len(),
                expected: rows,
            });
        }
        self.upload_if_dirty()?;
        let ecg_groups = self.n.div_ceil(ECG_CELLS_PER_GROUP);
        let mut enc = self
            .gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
            pass.set_pipeline(&self.pipes.ecg);
            pass.set_bind_group(0, &self.fields_bind, &[]);
            pass.set_bind_group(1, &self.step_binds[0], &[]);
            for chunk in &self.lead_field {
                pass.set_bind_group(2, &chunk.bind, &[]);
                pass.dispatch_workgroups(ecg_groups, chunk.rows, 1);
            }
        }
        self.gpu.queue.submit([enc.finish()]);
        let mut at = 0;
        for chunk in &self.lead_field {
            let bytes = self.read_back(&chunk.partials, 0, chunk.partials.size())?;
            let partials: Vec<f32> = bytemuck::pod_collect_to_vec(&bytes);
            for r in 0..chunk.rows as usize {
                let g = ecg_groups as usize;
                out[at + r] = partials[r * g..(r + 1) * g]
                    .iter()
                    .map(|&x| f64::from(x))
                    .sum();
            }
            at += chunk.rows as usize;
        }
        Ok(())
    }
}

/// Bytes one storage binding may hold: the device's limits, or the test's cap below them.
fn binding_limit(limits: &wgpu::Limits, options: &GpuOptions) -> u64 {
    limits
        .max_storage_buffer_binding_size
        .min(limits.max_buffer_size)
        .min(options.max_binding_bytes.unwrap_or(u64::MAX))
}

/// Substeps of explicit diffusion (the GPU has no implicit solver): as the CPU's `Explicit`
/// when asked for it (refusing an unstable dt), as many as stability needs otherwise.
fn gpu_substeps(config: &MonodomainConfig, op: &DiffusionOperator) -> Result<u64, SolverError> {
    if config.diffusion == DiffusionScheme::Explicit {
        op.check_explicit(config.dt_ms)?;
        return Ok(1);
    }
    let k = explicit_substeps(config.dt_ms, op);
    if k > MAX_SUBSTEPS {
        return Err(SolverError::Parameter {
            name: "dt_ms",
            value: config.dt_ms,
            expected: "small enough for explicit diffusion on the GPU in at most 1000 substeps",
        });
    }
    Ok(k)
}

/// The operator's rows on the device: row starts then columns (u32), entries (f32).
fn operator_bind(
    gpu: &GpuDevice,
    layout: &wgpu::BindGroupLayout,
    op: &DiffusionOperator,
) -> Result<wgpu::BindGroup, SolverError> {
    let (starts, cols, vals) = op.csr();
    let mut idx: Vec<u32> = starts.to_vec();
    idx.extend_from_slice(cols);
    let vals: Vec<f32> = vals.iter().map(|&a| a as f32).collect();
    let max = gpu
        .limits
        .max_storage_buffer_binding_size
        .min(gpu.limits.max_buffer_size);
    if idx.len() as u64 * 4 > max {
        return Err(SolverError::Device(format!(
            "{}: the diffusion operator's {} non-zeros exceed the storage binding limit of {max} bytes",
            gpu.info.name,
            cols.len()
        )));
    }
    let device = &gpu.device;
    gpu.scoped("uploading the diffusion operator", || {
        let idx_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("operator rows"),
            contents: bytemuck::cast_slice(&idx),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let val_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("operator entries"),
            contents: bytemuck::cast_slice(&vals),
            usage: wgpu::BufferUsages::STORAGE,
        });
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("spmv"),
            layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: idx_buf.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: val_buf.as_entire_binding(),
                },
            ],
        })
    })
}

/// Writes state `y` (V first) of cell `c` into the host store.
fn write_cell(host: &mut [f32], n: usize, model: &DeviceModel, c: usize, y: &[f64]) {
    for (s, &(r, comp)) in model.rows.iter().enumerate() {
        let (hi, lo) = split(y[s]);
        host[r as usize * n + c] = if comp { hi } else { y[s] as f32 };
        if comp {
            host[(r as usize + 1) * n + c] = lo;
        }
    }
}

impl TissueSolver for GpuSimulation {
    fn backend(&self) -> BackendKind {
        BackendKind::Gpu
    }

    fn device(&self) -> String {
        format!("gpu: {}", self.gpu.describe())
    }

    fn model(&self) -> CellModelKind {
        self.kind
    }

    fn config(&self) -> &MonodomainConfig {
        &self.config
    }

    fn len(&self) -> usize {
        self.n as usize
    }

    fn time_ms(&self) -> f64 {
        self.steps as f64 * self.config.dt_ms
    }

    fn steps(&self) -> u64 {
        self.steps
    }

    fn cell_classes(&self) -> Vec<(CellType, CellCondition)> {
        self.keys.clone()
    }

    fn set_cell_state(
        &mut self,
        cell_type: CellType,
        condition: CellCondition,
        y: &[f64],
    ) -> Result<usize, SolverError> {
        let expected = self.model.rows.len();
        if y.len() != expected {
            return Err(SolverError::StateLength {
                got: y.len(),
                expected,
            });
        }
        let Some(idx) = self.keys.iter().position(|k| *k == (cell_type, condition)) else {
            return Ok(0);
        };
        let nu = self.n as usize;
        self.download()?;
        let Self {
            host,
            model,
            param_index,
            ..
        } = self;
        let host = host
            .as_mut()
            .ok_or_else(|| SolverError::Device("field store missing".into()))?;
        let mut count = 0;
        for (c, &p) in param_index.iter().enumerate() {
            if p as usize == idx {
                write_cell(host, nu, model, c, y);
                count += 1;
            }
        }
        self.reset_tracking();
        Ok(count)
    }

    fn advance_to(&mut self, t_ms: f64) -> Result<(), SolverError> {
        let dt = self.config.dt_ms;
        let target = ((t_ms - 0.5 * dt) / dt).ceil().max(0.0) as u64;
        if target <= self.steps {
            return Ok(());
        }
        while self.steps < target {
            let count = (target - self.steps).min(u64::from(self.options.steps_per_submit)) as u32;
            self.run_steps(count)?;
        }
        self.check_finite()
    }

    fn write_vm_mv(&mut self, out: &mut [f32]) -> Result<(), SolverError> {
        let v = self.read_row(ROW_V)?;
        let k = out.len().min(v.len());
        out[..k].copy_from_slice(&v[..k]);
        Ok(())
    }

    fn activation_times_ms(&mut self) -> Result<&[f32], SolverError> {
        self.activation = self.read_row(ROW_ACT)?;
        Ok(&self.activation)
    }

    fn repolarisation_times_ms(&mut self) -> Result<&[f32], SolverError> {
        self.repolarisation = self.read_row(ROW_REP)?;
        Ok(&self.repolarisation)
    }

    fn traffic_bytes_per_cell_step(&self) -> Option<f64> {
        Some(self.state_bytes_per_cell_step())
    }

    fn upload_lead_field(&mut self, weights: &[f32], rows: usize) -> Result<bool, SolverError> {
        GpuSimulation::upload_lead_field(self, weights, rows)?;
        Ok(true)
    }

    fn lead_field_potentials(&mut self, out: &mut [f64]) -> Result<(), SolverError> {
        GpuSimulation::lead_field_potentials(self, out)
    }

    fn set_conductivity(
        &mut self,
        mesh: &VoxelMesh,
        conductivity: Conductivity,
    ) -> Result<(), SolverError> {
        let (config, op) = reconfigure(&self.config, self.n as usize, mesh, conductivity)?;
        let substeps = gpu_substeps(&config, &op)?;
        self.spmv_bind = operator_bind(&self.gpu, &self.pipes.spmv_layout, &op)?;
        self.substeps = substeps;
        self.config = config;
        Ok(())
    }
}
