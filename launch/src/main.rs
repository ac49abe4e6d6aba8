// Training allocates and frees tensors of megabytes every step; glibc's
// malloc hands them back to the kernel and faults them in again, which
// took a third of a training step's time (perf). mimalloc keeps them.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    if std::env::args_os().nth(1).is_some_and(|a| a == "train") {
        // SAFETY: the first thing the process does; no other thread runs.
        unsafe { graspline_nets::train::kernels_on_calling_thread() };
    }
    std::process::exit(graspline::main_with_args(std::env::args_os()));
}
