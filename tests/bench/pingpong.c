/* The UDP multicast bus's ceiling: one datagram each way per round trip between two processes,
 * with the rig's socket set-up (receive socket bound to the group and port with SO_REUSEADDR/
 * SO_REUSEPORT, joined on 127.0.0.1; send socket bound to 127.0.0.1:0, connected to the group,
 * IP_MULTICAST_IF 127.0.0.1, TTL 0, loop on; own echoes dropped by the same classic BPF filter
 * the rig uses). SPIN_US = 0: blocking receives, one wake-up per datagram and side; SPIN_US > 0:
 * each receive polls without sleeping for up to SPIN_US first (as the rig's lockstep
 * --busy-poll-us does), then blocks.
 *
 * FRAMES > 1: each side sends FRAMES datagrams per turn (one sendmmsg) and waits for FRAMES: the
 * bus's ceiling for the rig's pattern (3 out, 3 back).
 *
 *   pingpong GROUP PORT SECONDS [SPIN_US [FRAMES]]
 * prints {"round_trips": N, "seconds": S, "per_s": R, "frames": F, "spin_us": U}
 */
#define _GNU_SOURCE
#include <arpa/inet.h>
#include <linux/filter.h>
#include <netinet/in.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

static void die(const char *what) { perror(what); exit(2); }

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

struct bus { int rx, tx; };

static double spin_s;
static int frames = 1;
static char msg[80];

/* One turn: FRAMES datagrams in one system call. */
static int tx(int fd) {
    struct iovec iov[64];
    struct mmsghdr m[64];
    memset(m, 0, sizeof m);
    for (int i = 0; i < frames; i++) {
        iov[i].iov_base = msg;
        iov[i].iov_len = sizeof msg;
        m[i].msg_hdr.msg_iov = &iov[i];
        m[i].msg_hdr.msg_iovlen = 1;
    }
    return sendmmsg(fd, m, frames, 0) == frames ? 0 : -1;
}

/* A receive that busy-polls for up to spin_s before it blocks. */
static ssize_t rx(int fd, char *buf, size_t len) {
    if (spin_s > 0) {
        double t0 = now_s();
        do {
            ssize_t n = recv(fd, buf, len, MSG_DONTWAIT);
            if (n >= 0) return n;
        } while (now_s() - t0 < spin_s);
    }
    return recv(fd, buf, len, 0);
}

static struct bus open_bus(const char *group, int port) {
    struct bus b;
    int one = 1;
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons(port)};
    inet_pton(AF_INET, group, &a.sin_addr);
    b.rx = socket(AF_INET, SOCK_DGRAM, 0);
    if (b.rx < 0) die("socket");
    setsockopt(b.rx, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    setsockopt(b.rx, SOL_SOCKET, SO_REUSEPORT, &one, sizeof one);
    if (bind(b.rx, (struct sockaddr *)&a, sizeof a)) die("bind rx");
    struct ip_mreq m;
    m.imr_multiaddr = a.sin_addr;
    inet_pton(AF_INET, "127.0.0.1", &m.imr_interface);
    if (setsockopt(b.rx, IPPROTO_IP, IP_ADD_MEMBERSHIP, &m, sizeof m)) die("membership");

    b.tx = socket(AF_INET, SOCK_DGRAM, 0);
    struct in_addr lo;
    inet_pton(AF_INET, "127.0.0.1", &lo);
    if (setsockopt(b.tx, IPPROTO_IP, IP_MULTICAST_IF, &lo, sizeof lo)) die("multicast if");
    unsigned char ttl = 0, loop = 1;
    setsockopt(b.tx, IPPROTO_IP, IP_MULTICAST_TTL, &ttl, sizeof ttl);
    setsockopt(b.tx, IPPROTO_IP, IP_MULTICAST_LOOP, &loop, sizeof loop);
    struct sockaddr_in l = {.sin_family = AF_INET, .sin_port = 0, .sin_addr = lo};
    if (bind(b.tx, (struct sockaddr *)&l, sizeof l)) die("bind tx");
    if (connect(b.tx, (struct sockaddr *)&a, sizeof a)) die("connect");
    socklen_t ln = sizeof l;
    getsockname(b.tx, (struct sockaddr *)&l, &ln);
    /* Drop own echoes in the kernel: UDP source port (offset 0) and IP source address. */
    struct sock_filter f[] = {
        BPF_STMT(BPF_LD | BPF_H | BPF_ABS, 0),
        BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, ntohs(l.sin_port), 0, 3),
        BPF_STMT(BPF_LD | BPF_W | BPF_ABS, SKF_NET_OFF + 12),
        BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, ntohl(lo.s_addr), 0, 1),
        BPF_STMT(BPF_RET | BPF_K, 0),
        BPF_STMT(BPF_RET | BPF_K, 0xffffffff),
    };
    struct sock_fprog p = {.len = sizeof f / sizeof f[0], .filter = f};
    if (setsockopt(b.rx, SOL_SOCKET, SO_ATTACH_FILTER, &p, sizeof p)) die("filter");
    return b;
}

int main(int argc, char **argv) {
    if (argc < 4 || argc > 6) { fprintf(stderr, "usage: pingpong GROUP PORT SECONDS [SPIN_US [FRAMES]]\n"); return 2; }
    spin_s = argc >= 5 ? atof(argv[4]) * 1e-6 : 0;
    frames = argc >= 6 ? atoi(argv[5]) : 1;
    if (frames < 1 || frames > 64) { fprintf(stderr, "FRAMES: 1..64\n"); return 2; }
    const char *group = argv[1];
    int port = atoi(argv[2]);
    double secs = atof(argv[3]);
    /* About the size of one of the rig's encoded frames. */
    char buf[4096];
    memset(msg, 0xa5, sizeof msg);
    int ready[2];
    if (pipe(ready)) die("pipe");
    pid_t child = fork();
    if (child < 0) die("fork");
    if (child == 0) {
        struct bus b = open_bus(group, port);
        if (write(ready[1], "r", 1) != 1) die("ready");
        for (;;) {
            for (int i = 0; i < frames; i++) {
                ssize_t n = rx(b.rx, buf, sizeof buf);
                if (n < 0) die("pong recv");
                if (n == 1) return 0; /* the stop datagram */
            }
            if (tx(b.tx) < 0) die("pong send");
        }
    }
    struct bus b = open_bus(group, port);
    char c;
    if (read(ready[0], &c, 1) != 1) die("wait for pong");
    struct timeval tv = {.tv_sec = 1};
    setsockopt(b.rx, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    long n = 0;
    /* Warm-up, then the timed part. */
    for (int i = 0; i < 1000; i++) {
        if (tx(b.tx) < 0) die("warm-up send");
        for (int j = 0; j < frames; j++)
            if (rx(b.rx, buf, sizeof buf) < 0) die("warm-up recv");
    }
    double t0 = now_s(), t;
    do {
        for (int i = 0; i < 256; i++) {
            if (tx(b.tx) < 0) die("ping send");
            for (int j = 0; j < frames; j++)
                if (rx(b.rx, buf, sizeof buf) < 0) die("ping recv");
        }
        n += 256;
        t = now_s();
    } while (t - t0 < secs);
    send(b.tx, "x", 1, 0);
    waitpid(child, NULL, 0);
    printf("{\"round_trips\": %ld, \"seconds\": %.6f, \"per_s\": %.1f, \"frames\": %d, \"spin_us\": %g}\n",
           n, t - t0, n / (t - t0), frames, spin_s * 1e6);
    return 0;
}
