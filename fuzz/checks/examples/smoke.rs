//! A quick stable smoke run without coverage guidance: mutated seeds through every check,
//! `cargo run -p rig-fuzz-checks --example smoke [ITERATIONS] [TARGET]`. Failing inputs go
//! to /tmp/fuzz-smoke/<target>-<n>. The real fuzzing is tests/bench/fuzz.sh.

use std::path::Path;

#[global_allocator]
static GLOBAL: rig_rt::alloc_count::CountingAlloc = rig_rt::alloc_count::CountingAlloc;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let iters: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(2000);
    let only = args.get(2).cloned();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus");
    std::fs::create_dir_all("/tmp/fuzz-smoke").unwrap();
    std::panic::set_hook(Box::new(|_| {}));
    let mut x: u64 = 0x2545_F491_4F6C_DD1D;
    let mut rnd = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    for t in rig_fuzz_checks::TARGETS {
        if only.as_deref().is_some_and(|o| o != *t) {
            continue;
        }
        let seeds: Vec<Vec<u8>> = std::fs::read_dir(root.join(t))
            .map(|rd| {
                rd.filter_map(|e| std::fs::read(e.ok()?.path()).ok())
                    .collect()
            })
            .unwrap_or_default();
        let mut fails = 0;
        for i in 0..iters {
            let mut d = seeds[rnd() as usize % seeds.len()].clone();
            for _ in 0..(rnd() % 8 + 1) {
                let r = rnd();
                match r % 5 {
                    0 if !d.is_empty() => {
                        let k = (r >> 8) as usize % d.len();
                        d[k] = (r >> 32) as u8;
                    }
                    1 if !d.is_empty() => {
                        let k = (r >> 8) as usize % d.len();
                        d.remove(k);
                    }
                    2 => {
                        let k = (r >> 8) as usize % (d.len() + 1);
                        d.insert(k, (r >> 32) as u8);
                    }
                    3 if !d.is_empty() => {
                        let k = (r >> 8) as usize % d.len();
                        d[k] ^= 1 << ((r >> 40) % 8);
                    }
                    _ => {
                        let k = (r >> 8) as usize % (d.len() + 1);
                        let b = [b'0', b'9', b'-', b'e', b'"', b',', b'{', b'}', 0xFF, 0x7F];
                        d.insert(k, b[(r >> 32) as usize % b.len()]);
                    }
                }
            }
            let r = std::panic::catch_unwind(|| rig_fuzz_checks::run(t, &d));
            if r.is_err() {
                fails += 1;
                if fails <= 3 {
                    std::fs::write(format!("/tmp/fuzz-smoke/{t}-{i}"), &d).unwrap();
                }
            }
        }
        println!("{t}: {iters} inputs, {fails} failures");
    }
}
