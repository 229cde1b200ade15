//! `tandem-recorder --out FILE.mcap [--config FILE]`: records every topic
//! until SIGINT/SIGTERM, then writes the drop counts and the summary.
//! `tandem run --sim --record FILE` starts it; see the crate docs for why it
//! cannot stall the pipeline.
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

fn main() -> std::process::ExitCode {
    tandem_service::serve::<tandem_recorder::Recorder>()
}
