# GitLab CI: the bench suite in lockstep on the userspace UDP bus (no root, no CAN), JUnit
# into the merge request's test report, the HTML report and records as artifacts. Include it
# from .gitlab-ci.yml (`include: local: examples/bench-tests/ci/gitlab-ci.yml`) or copy it.
stages: [bench]

bench-tests:
  stage: bench
  image: rust:1.85
  variables:
    CARGO_TERM_COLOR: never
  script:
    - cargo build --release -p plant-emulator -p target-rt
    - target/release/target-rt test examples/bench-tests/*.toml --jobs 2 --junit bench-junit.xml --report-dir bench-report
  artifacts:
    when: always
    reports:
      junit: bench-junit.xml
    paths:
      - bench-report/
    expire_in: 2 weeks

# The same suite on vcan where the runner's kernel has it (a privileged runner with the vcan
# module): every test on vcan0, one at a time (`--bus`).
bench-tests-vcan:
  stage: bench
  image: rust:1.85
  tags: [privileged]
  rules:
    - if: $BENCH_VCAN == "1"
  script:
    - modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0
    - cargo build --release -p plant-emulator -p target-rt
    - target/release/target-rt test examples/bench-tests/*.toml --bus socketcan:vcan0 --junit bench-junit.xml --report-dir bench-report
  artifacts:
    when: always
    reports:
      junit: bench-junit.xml
    paths:
      - bench-report/
