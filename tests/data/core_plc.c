/* An independent PLC for the interop tests: libmodbus (C), not the project's pymodbus server.
 *
 * It serves only the documented core map and behaves as the bench expects a PLC to behave:
 * the control/status state machine (enable, run, fault reset, stop), a heartbeat watchdog,
 * the heartbeat echo, a cycle counter that counts 10 ms scans, and a first-order speed response
 * of each motor to its setpoint (so the feedback moves). Nothing beyond the core map answers:
 * any other address, coil or discrete input is exception 2, as a real PLC's map would be.
 *
 * The layout is given on the command line, so the same program stands in for the PLCs the rig's
 * presets describe:
 *   table=input|holding  feedback in input registers (FC4) or holding registers (FC3)
 *   sp=N                 first holding register of the setpoints (hoist, crowd, control, heartbeat)
 *   fb=N                 first register of the feedback (4 measured values, then status, fault,
 *                        heartbeat echo, cycle counter)
 *   type=float32|int32|int16   measured values' type; scale=K counts per rpm (integers),
 *                        fscale=K counts per N of the forces (default: scale)
 *   order=big|little     32-bit word order
 *   unit=N|any           the unit id answered (others: exception 11)
 *   spunit=uA|counts     setpoints in microamps or analog-output counts (27648 at 20 mA)
 *
 * usage: core_plc PORT [key=value ...]   (PORT 0 = a free port; prints "port N" when listening)
 */
#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <modbus/modbus.h>
#include <netinet/in.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#define CW_ENABLE 1
#define CW_RUN 2
#define CW_RESET 4
#define CW_STOP 8
#define ST_READY 1
#define ST_RUNNING 2
#define ST_FAULT 4
#define ST_WATCHDOG 8
#define ST_STOPPED 32

static const double CYCLE_S = 0.010, WATCHDOG_S = 0.200, TAU_S = 0.08;
static const double FULL_RPM[2] = {1460.0, 1430.0};

static int fb_holding = 0, sp0 = 0, fb0 = 0, width = 2, little = 0, unit = 1, counts = 0;
static char type[16] = "float32";
static double scale = 1.0, fscale = -1.0;

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void put32(uint16_t *regs, uint32_t bits)
{
    uint16_t hi = bits >> 16, lo = bits & 0xFFFF;
    regs[0] = little ? lo : hi;
    regs[1] = little ? hi : lo;
}

static void put_value(uint16_t *regs, double v, double scale)
{
    if (strcmp(type, "float32") == 0) {
        float f = (float)v;
        uint32_t bits;
        memcpy(&bits, &f, sizeof bits);
        put32(regs, bits);
    } else if (strcmp(type, "int32") == 0) {
        put32(regs, (uint32_t)(int32_t)lround(v * scale));
    } else {
        long n = lround(v * scale);
        n = n > 32767 ? 32767 : n < -32768 ? -32768 : n;
        regs[0] = (uint16_t)(int16_t)n;
    }
}

int main(int argc, char **argv)
{
    if (argc < 2) {
        fprintf(stderr, "usage: %s PORT [table=input|holding sp=N fb=N type=T scale=K order=O unit=N]\n", argv[0]);
        return 2;
    }
    for (int i = 2; i < argc; i++) {
        char *eq = strchr(argv[i], '=');
        if (!eq) {
            fprintf(stderr, "bad option %s\n", argv[i]);
            return 2;
        }
        *eq = 0;
        const char *k = argv[i], *v = eq + 1;
        if (!strcmp(k, "table")) fb_holding = !strcmp(v, "holding");
        else if (!strcmp(k, "sp")) sp0 = atoi(v);
        else if (!strcmp(k, "fb")) fb0 = atoi(v);
        else if (!strcmp(k, "type")) snprintf(type, sizeof type, "%s", v);
        else if (!strcmp(k, "scale")) scale = atof(v);
        else if (!strcmp(k, "order")) little = !strcmp(v, "little");
        else if (!strcmp(k, "fscale")) fscale = atof(v);
        else if (!strcmp(k, "unit")) unit = strcmp(v, "any") ? atoi(v) : -1;
        else if (!strcmp(k, "spunit")) counts = !strcmp(v, "counts");
        else {
            fprintf(stderr, "unknown option %s\n", k);
            return 2;
        }
    }
    width = strcmp(type, "int16") == 0 ? 1 : 2;
    if (fscale < 0)
        fscale = scale;
    int nfb = 4 * width + 4;
    /* One range per table (libmodbus answers exception 2 outside it). With the feedback in holding
     * registers the setpoints and the feedback share one block (one S7 data block). */
    int h_start = sp0, h_count = 4, i_start = 0, i_count = 0;
    if (fb_holding) {
        int lo = sp0 < fb0 ? sp0 : fb0, hi = sp0 + 4 > fb0 + nfb ? sp0 + 4 : fb0 + nfb;
        h_start = lo;
        h_count = hi - lo;
    } else {
        i_start = fb0;
        i_count = nfb;
    }
    modbus_t *ctx = modbus_new_tcp("127.0.0.1", atoi(argv[1]));
    modbus_mapping_t *map = modbus_mapping_new_start_address(0, 0, 0, 0, h_start, h_count, i_start, i_count);
    if (ctx == NULL || map == NULL) {
        fprintf(stderr, "cannot allocate\n");
        return 1;
    }
    uint16_t *fbtab = fb_holding ? map->tab_registers + (fb0 - h_start) : map->tab_input_registers;
    uint16_t *sptab = map->tab_registers + (sp0 - h_start);
    int server = modbus_tcp_listen(ctx, 4);
    if (server < 0) {
        fprintf(stderr, "listen: %s\n", modbus_strerror(errno));
        return 1;
    }
    struct sockaddr_in addr;
    socklen_t len = sizeof addr;
    getsockname(server, (struct sockaddr *)&addr, &len);
    /* The port is announced after the first scan, so the first read already sees a running PLC. */
    int announced = 0;
    double speed[2] = {0, 0}, next = now_s(), hb_change = now_s();
    int fault = 0, prev_cw = 0, state_running = 0, armed = 0;
    uint16_t counter = 0, last_hb = 0;
    fd_set clients;
    FD_ZERO(&clients);
    int maxfd = server;
    uint8_t query[MODBUS_TCP_MAX_ADU_LENGTH];
    for (;;) {
        double wait = next - now_s();
        if (wait > 0) {
            fd_set rd = clients;
            FD_SET(server, &rd);
            struct timeval tv = {(long)wait, (long)((wait - (long)wait) * 1e6)};
            int n = select(maxfd + 1, &rd, NULL, NULL, &tv);
            if (n < 0 && errno != EINTR)
                break;
            for (int fd = 0; n > 0 && fd <= maxfd; fd++) {
                if (!FD_ISSET(fd, &rd))
                    continue;
                if (fd == server) {
                    int c = accept(server, NULL, NULL);
                    if (c >= 0) {
                        FD_SET(c, &clients);
                        if (c > maxfd) maxfd = c;
                    }
                    continue;
                }
                modbus_set_socket(ctx, fd);
                int rc = modbus_receive(ctx, query);
                if (rc > 0) {
                    if (unit >= 0 && query[6] != unit)
                        modbus_reply_exception(ctx, query, MODBUS_EXCEPTION_GATEWAY_TARGET);
                    else
                        modbus_reply(ctx, query, rc, map);
                } else if (rc < 0) {
                    close(fd);
                    FD_CLR(fd, &clients);
                }
            }
            continue;
        }
        /* One scan. */
        double t = now_s();
        next += CYCLE_S;
        if (next < t)
            next = t + CYCLE_S; /* late: skip, do not make up */
        int cw = sptab[2];
        uint16_t hb = sptab[3];
        int stop = cw & CW_STOP, enable = (cw & CW_ENABLE) && !stop, run = enable && (cw & CW_RUN);
        if ((cw & CW_RESET) && !(prev_cw & CW_RESET))
            fault = 0, hb_change = t;
        prev_cw = cw;
        if (hb != last_hb)
            last_hb = hb, hb_change = t;
        if (enable && !armed)
            hb_change = t;
        armed = enable;
        if (armed && t - hb_change > WATCHDOG_S)
            fault = 1;
        state_running = run && !fault;
        for (int m = 0; m < 2; m++) {
            double mA = counts ? sptab[m] * 20.0 / 27648.0 : sptab[m] / 1000.0;
            double target = state_running ? fmin(fmax(mA / 20.0, 0.0), 1.0) * FULL_RPM[m] : 0.0;
            speed[m] += (target - speed[m]) * CYCLE_S / TAU_S;
        }
        double force[2] = {4000.0 + 3.0 * speed[0], 2.0 * speed[1]};
        for (int m = 0; m < 2; m++) {
            put_value(fbtab + m * width, speed[m], scale);
            put_value(fbtab + (2 + m) * width, force[m], fscale);
        }
        uint16_t status = fault ? ST_FAULT | (fault == 1 ? ST_WATCHDOG : 0) : ST_READY;
        status |= state_running ? ST_RUNNING : ST_STOPPED;
        fbtab[4 * width] = status;
        fbtab[4 * width + 1] = fault;
        fbtab[4 * width + 2] = hb;
        fbtab[4 * width + 3] = ++counter;
        if (!announced) {
            printf("port %d\n", ntohs(addr.sin_port));
            fflush(stdout);
            announced = 1;
        }
    }
    modbus_mapping_free(map);
    modbus_free(ctx);
    close(server);
    return 0;
}
