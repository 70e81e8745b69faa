//! FlashMix on an STM32H743 (Cortex-M7 at up to 480 MHz).
//!
//! Localises every scan of the embedded scan set with the embedded model blob (both read
//! in place from flash) and logs one defmt line per scan over RTT: the pose's and the
//! confidence's f32 bit patterns (as `flashmix board-data` writes them in
//! `expected.txt`), the sampling starts, the point count and the DWT cycle count. Runs on the reset clock (64 MHz HSI); flash and run it with
//! `probe-rs run --chip STM32H743ZITx` (see boards/README.md).
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use defmt_rtt as _;
use panic_probe as _;

flashmix_firmware::embed_board_data!();

#[entry]
fn main() -> ! {
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        defmt::panic!("core peripherals already taken");
    };
    cp.DCB.enable_trace();
    cp.DWT.enable_cycle_counter();
    let Some(scratch) =
        cortex_m::singleton!(: [f32; sizes::SCRATCH_LEN] = [0.0; sizes::SCRATCH_LEN])
    else {
        defmt::panic!("scratch already taken");
    };
    let Some(fps_buffers) = cortex_m::singleton!(: Sampler = Sampler::new()) else {
        defmt::panic!("sampler buffers already taken");
    };
    defmt::info!(
        "flashmix stm32h7: model {=usize} bytes, {=usize} scans, scratch {=usize} bytes",
        MODEL.0.len(),
        sizes::SCANS,
        sizes::SCRATCH_LEN * 4
    );
    let mut last = 0u32;
    let mut high = 0u64;
    let clock = || {
        // DWT's 32-bit cycle counter wraps every ~9 s at 480 MHz: extend it.
        let now = cortex_m::peripheral::DWT::cycle_count();
        if now < last {
            high += 1 << 32;
        }
        last = now;
        high | now as u64
    };
    let report = |l: &flashmix_firmware::Localized| {
        let b = l.estimate.bits().0;
        defmt::info!(
            "pose {=usize} {=u32:08x} {=u32:08x} {=u32:08x} {=u32:08x} {=u32:08x} {=u32:08x} {=u32:08x} {=u32:08x} starts={=usize} points={=usize} cycles={=u64} fps_cycles={=u64}",
            l.scan,
            b[0],
            b[1],
            b[2],
            b[3],
            b[4],
            b[5],
            b[6],
            l.estimate.confidence_bits(),
            l.starts,
            l.points,
            l.ticks,
            l.fps_ticks
        );
        let st = l.stages;
        defmt::info!(
            "stages {=usize} sample={=u64} token_mixing={=u64} channel_mixing={=u64} aggregation={=u64} predictor={=u64} head={=u64}",
            l.scan,
            st.sample,
            st.token_mixing,
            st.channel_mixing,
            st.aggregation,
            st.predictor,
            st.head
        );
    };
    match flashmix_firmware::run(
        &MODEL.0,
        &SCANS.0,
        sizes::STARTS,
        scratch,
        fps_buffers,
        clock,
        report,
    ) {
        Ok(n) => defmt::info!(
            "done scans={=usize} multiply_adds={=u64}",
            n,
            sizes::MULTIPLY_ADDS
        ),
        Err(e) => defmt::error!("error: {}", e),
    }
    loop {
        cortex_m::asm::wfi();
    }
}
