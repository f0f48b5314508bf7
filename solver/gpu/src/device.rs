//! Adapter and device: the best Vulkan adapter there is, with its own limits requested.

use std::sync::{Arc, Mutex};

use cardiotwin_solver::SolverError;

/// What a clear error says when there is no adapter.
const NO_ADAPTER_HINT: &str = "no Vulkan GPU adapter found: install the GPU's Vulkan driver and \
     loader (libvulkan1), or Mesa's software driver for tests (apt-get install mesa-vulkan-drivers \
     libvulkan1), or run with --backend cpu";

/// An opened device and what it is.
#[derive(Debug)]
pub struct GpuDevice {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub limits: wgpu::Limits,
    /// Errors the device reported outside an error scope (a lost device, a failed
    /// submission), taken and turned into `SolverError::Device` at the next check.
    errors: Arc<Mutex<Vec<String>>>,
}

fn rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}

fn best_adapter() -> Result<wgpu::Adapter, SolverError> {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends: wgpu::Backends::VULKAN,
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    });
    let mut adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::VULKAN));
    adapters.sort_by_key(|a| rank(a.get_info().device_type));
    adapters
        .into_iter()
        .next()
        .ok_or_else(|| SolverError::Device(NO_ADAPTER_HINT.into()))
}

/// The adapter a simulation would use, in one line (`name (type, driver)`), or why none.
pub fn adapter_summary() -> Result<String, SolverError> {
    let info = best_adapter()?.get_info();
    Ok(describe(&info))
}

fn describe(info: &wgpu::AdapterInfo) -> String {
    format!(
        "{} ({:?}, {} {})",
        info.name, info.device_type, info.driver, info.driver_info
    )
}

impl GpuDevice {
    /// Opens the best adapter (discrete before integrated before software) with every limit
    /// it offers, so large meshes get its real binding and workgroup limits.
    pub fn open() -> Result<Self, SolverError> {
        let adapter = best_adapter()?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("cardiotwin solver"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| {
            SolverError::Device(format!("{}: could not open the device: {e}", info.name))
        })?;
        let errors: Arc<Mutex<Vec<String>>> = Arc::default();
        let sink = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut v) = sink.lock() {
                v.push(e.to_string());
            }
        }));
        tracing::info!("GPU adapter {}", describe(&info));
        Ok(Self {
            device,
            queue,
            info,
            limits,
            errors,
        })
    }

    pub fn describe(&self) -> String {
        describe(&self.info)
    }

    /// The first error the device reported since the last check.
    pub fn check(&self) -> Result<(), SolverError> {
        let first = match self.errors.lock() {
            Ok(mut v) => v.drain(..).next(),
            Err(_) => Some("error log poisoned".into()),
        };
        match first {
            Some(e) => Err(SolverError::Device(format!("{}: {e}", self.info.name))),
            None => Ok(()),
        }
    }

    /// Runs `f` inside a validation scope and returns what it made, or the error it caused
    /// (a shader that does not compile, a binding over a limit).
    pub fn scoped<T>(&self, what: &str, f: impl FnOnce() -> T) -> Result<T, SolverError> {
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        match pollster::block_on(scope.pop()) {
            Some(e) => Err(SolverError::Device(format!("{what}: {e}"))),
            None => Ok(out),
        }
    }

    /// Blocks until the queue is idle.
    pub fn wait(&self) -> Result<(), SolverError> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| SolverError::Device(format!("{}: {e}", self.info.name)))?;
        self.check()
    }
}

/// The device's buffer-to-buffer copy bandwidth in GB/s, counting the read and the write:
/// the ceiling a memory-bound kernel can reach. Copies 1 GiB ten times (64 MiB on a
/// software driver, whose memory is the host's).
pub fn copy_bandwidth_gb_s() -> Result<f64, SolverError> {
    let gpu = GpuDevice::open()?;
    let size: u64 = if gpu.info.device_type == wgpu::DeviceType::Cpu {
        64 << 20
    } else {
        1 << 30
    };
    let bytes = gpu.limits.max_buffer_size.min(size) & !3;
    let make = |usage| {
        gpu.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("bandwidth"),
            size: bytes,
            usage,
            mapped_at_creation: false,
        })
    };
    let (src, dst) = gpu.scoped("allocating the bandwidth buffers", || {
        (
            make(wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST),
            make(wgpu::BufferUsages::COPY_DST),
        )
    })?;
    let copy = |reps: u32| -> Result<f64, SolverError> {
        let start = std::time::Instant::now();
        let mut enc = gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
        for _ in 0..reps {
            enc.copy_buffer_to_buffer(&src, 0, &dst, 0, bytes);
        }
        gpu.queue.submit([enc.finish()]);
        gpu.wait()?;
        Ok(start.elapsed().as_secs_f64())
    };
    // The first submission pays for first-touch allocation.
    copy(1)?;
    let reps = 10;
    let s = copy(reps)?;
    Ok(2.0 * bytes as f64 * f64::from(reps) / s.max(1e-12) / 1e9)
}
