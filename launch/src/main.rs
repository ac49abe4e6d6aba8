// Training allocates and frees tensors of megabytes every step; glibc's
// malloc hands them back to the kernel and faults them in again, which
// took a third of a training step's time (perf). mimalloc keeps them.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    let args: Vec<_> = std::env::args_os().skip(1).take(2).collect();
    // Training runs its own threads; `bench pipeline`'s in-process
    // reference runs the stages on one thread, as each stage process does
    // (candle on two threads took longer than on one on these 2-core VMs).
    let one_thread = match args.as_slice() {
        [a, ..] if a == "train" => true,
        [a, b] => a == "bench" && b == "pipeline",
        _ => false,
    };
    // An installed copy with `models/` beside it reads its weights from
    // there, and so do the stage processes it starts (they inherit it).
    if std::env::var_os("GRASPLINE_MODELS").is_none()
        && let Some(dir) = std::env::current_exe()
            .ok()
            .and_then(|exe| graspline::models_beside(&exe))
    {
        // SAFETY: the first thing the process does; no other thread runs.
        unsafe { std::env::set_var("GRASPLINE_MODELS", dir) };
    }
    if one_thread {
        // SAFETY: before any thread of this process starts.
        unsafe { graspline_nets::train::kernels_on_calling_thread() };
    }
    std::process::exit(graspline::main_with_args(std::env::args_os()));
}
