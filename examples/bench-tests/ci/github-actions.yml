# GitHub Actions: copy to .github/workflows/bench-tests.yml. The bench suite in lockstep on the
# userspace UDP bus; JUnit published as a check (any JUnit action reads it) and the HTML report
# uploaded as an artifact. The vcan job runs where the runner's kernel has the vcan module.
name: bench-tests
on: [push, pull_request]
jobs:
  bench:
    runs-on: ubuntu-latest
    steps:
      - uses: actions/checkout@v4
      - uses: dtolnay/rust-toolchain@stable
      - run: cargo build --release -p plant-emulator -p target-rt
      - run: target/release/target-rt test examples/bench-tests/*.toml --jobs 2 --junit bench-junit.xml --report-dir bench-report
      - uses: actions/upload-artifact@v4
        if: always()
        with:
          name: bench-report
          path: |
            bench-report/
            bench-junit.xml
      - uses: mikepenz/action-junit-report@v4
        if: always()
        with:
          report_paths: bench-junit.xml
  bench-vcan:
    runs-on: ubuntu-latest
    continue-on-error: true
    steps:
      - uses: actions/checkout@v4
      - uses: dtolnay/rust-toolchain@stable
      - name: vcan0 (skipped where the kernel has no vcan)
        id: vcan
        run: |
          if sudo modprobe vcan 2>/dev/null; then
            sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0 && echo ok=1 >> "$GITHUB_OUTPUT"
          fi
      - if: steps.vcan.outputs.ok == '1'
        run: |
          cargo build --release -p plant-emulator -p target-rt
          target/release/target-rt test examples/bench-tests/*.toml --bus socketcan:vcan0 --junit bench-junit.xml --report-dir bench-report
