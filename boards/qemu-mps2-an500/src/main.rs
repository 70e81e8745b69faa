//! FlashMix on a Cortex-M7 under QEMU (`-machine mps2-an500`).
//!
//! Localises every scan of the embedded scan set with the embedded model blob (both read
//! in place from the image) and prints, over semihosting, one line per scan:
//!
//! ```text
//! pose <i> <7 x 8-digit hex: f32 bits of t x y z, q w x y z> <8-digit hex: f32 bits of the confidence> starts=<s> points=<n> instructions=<k> fps_instructions=<f>
//! stages <i> sample=<a> token_mixing=<b> channel_mixing=<c> aggregation=<d> predictor=<e> head=<f>
//! ```
//!
//! (the second line in instructions, where the first line's count went, summed over the
//! scan's sampling starts).
//!
//! then a `done` line, and exits with status 0 (1 on any error). Under
//! `-icount shift=0` QEMU's virtual time advances one nanosecond per instruction, so
//! SysTick counts instructions at a fixed rate; a two-instruction loop of known length
//! calibrates that rate at start-up, and the counts repeat exactly run to run.
#![no_std]
#![no_main]

use core::sync::atomic::{AtomicU32, Ordering};
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::{entry, exception};
use cortex_m_semihosting::{debug, hprintln};

flashmix_firmware::embed_board_data!();

/// SysTick wraps since start.
static WRAPS: AtomicU32 = AtomicU32::new(0);
const RELOAD: u32 = 0x00FF_FFFF;

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

/// SysTick ticks since start (24-bit counter plus counted wraps).
fn ticks() -> u64 {
    loop {
        let w = WRAPS.load(Ordering::Relaxed);
        let v = cortex_m::peripheral::SYST::get_current();
        if WRAPS.load(Ordering::Relaxed) == w {
            return w as u64 * (RELOAD as u64 + 1) + (RELOAD - v) as u64;
        }
    }
}

/// Runs `n` iterations of a two-instruction loop (`subs`, `bne`).
fn spin(n: u32) {
    if n == 0 {
        return;
    }
    // SAFETY: a register-only countdown loop; it touches no memory.
    unsafe {
        core::arch::asm!("1:", "subs {0}, {0}, #1", "bne 1b", inout(reg) n => _, options(nomem, nostack));
    }
}

#[entry]
fn main() -> ! {
    let code = match run() {
        Ok(()) => debug::EXIT_SUCCESS,
        Err(()) => debug::EXIT_FAILURE,
    };
    debug::exit(code);
    loop {
        cortex_m::asm::wfi();
    }
}

fn run() -> Result<(), ()> {
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        hprintln!("error: core peripherals already taken");
        return Err(());
    };
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(RELOAD);
    cp.SYST.clear_current();
    cp.SYST.enable_interrupt();
    cp.SYST.enable_counter();
    // The current value reads 0 until the counter first loads RELOAD.
    while cortex_m::peripheral::SYST::get_current() == 0 {
        spin(16);
    }

    // Instructions per tick, from a loop of known length (and its empty twin, to remove
    // the fixed cost of the call and the clock reads).
    const CAL: u32 = 4_000_000;
    let measure = |n| {
        let t = ticks();
        spin(n);
        ticks().saturating_sub(t)
    };
    let base = measure(1);
    let cal = measure(CAL + 1).saturating_sub(base).max(1);
    let per_tick = (2 * CAL as u64) as f64 / cal as f64;

    let Some(scratch) =
        cortex_m::singleton!(: [f32; sizes::SCRATCH_LEN] = [0.0; sizes::SCRATCH_LEN])
    else {
        hprintln!("error: scratch already taken");
        return Err(());
    };
    let Some(fps_buffers) = cortex_m::singleton!(: Sampler = Sampler::new()) else {
        hprintln!("error: sampler buffers already taken");
        return Err(());
    };
    hprintln!(
        "flashmix qemu-mps2-an500: model {} bytes, scans {} bytes ({} scans), scratch {} bytes, sampler {} bytes, {} instructions per tick",
        MODEL.0.len(),
        SCANS.0.len(),
        sizes::SCANS,
        sizes::SCRATCH_LEN * 4,
        core::mem::size_of::<Sampler>(),
        per_tick
    );
    let report = |l: &flashmix_firmware::Localized| {
        let instructions = (l.ticks as f64 * per_tick) as u64;
        let fps = (l.fps_ticks as f64 * per_tick) as u64;
        hprintln!(
            "pose {} {} {:08x} starts={} points={} instructions={} fps_instructions={}",
            l.scan,
            l.estimate.bits(),
            l.estimate.confidence_bits(),
            l.starts,
            l.points,
            instructions,
            fps
        );
        let st = l.stages;
        let ins = |t: u64| (t as f64 * per_tick) as u64;
        hprintln!(
            "stages {} sample={} token_mixing={} channel_mixing={} aggregation={} predictor={} head={}",
            l.scan,
            ins(st.sample),
            ins(st.token_mixing),
            ins(st.channel_mixing),
            ins(st.aggregation),
            ins(st.predictor),
            ins(st.head)
        );
    };
    let result = flashmix_firmware::run(
        &MODEL.0,
        &SCANS.0,
        sizes::STARTS,
        scratch,
        fps_buffers,
        ticks,
        report,
    );
    match result {
        Ok(n) => {
            hprintln!("done scans={} multiply_adds={}", n, sizes::MULTIPLY_ADDS);
            Ok(())
        }
        Err(e) => {
            hprintln!("error: {}", e);
            Err(())
        }
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    hprintln!("panic: {}", info);
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}
