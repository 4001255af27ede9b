/* A Modbus TCP server from another implementation (libmodbus), for the interop tests.
 *
 * Serves the default register map of the rig with known values: input registers 0-7 hold
 * hoist/crowd speed and force as float32 in the word order given on the command line
 * ("big": high word at the lower address; "little": low word first), 8 status word, 9 fault code,
 * 10 heartbeat echo (copied from holding register 3 after every request), 11 a request counter,
 * 12-23 zero (the extra inputs of the default map).
 *
 * usage: libmodbus_server PORT big|little    (PORT 0 = a free port; prints "port N" when listening)
 */
#include <arpa/inet.h>
#include <errno.h>
#include <modbus/modbus.h>
#include <netinet/in.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

int main(int argc, char **argv)
{
    if (argc != 3) {
        fprintf(stderr, "usage: %s PORT big|little\n", argv[0]);
        return 2;
    }
    int little = strcmp(argv[2], "little") == 0;
    modbus_t *ctx = modbus_new_tcp("127.0.0.1", atoi(argv[1]));
    modbus_mapping_t *map = modbus_mapping_new(0, 0, 4, 24);
    if (ctx == NULL || map == NULL) {
        fprintf(stderr, "cannot allocate\n");
        return 1;
    }
    const float values[4] = {1234.5f, -12.25f, 38760.0f, 0.0625f};
    for (int i = 0; i < 4; i++) {
        /* The IEEE-754 bits split by hand: libmodbus 3.1.6's modbus_set_float_abcd swaps bytes. */
        uint32_t bits;
        memcpy(&bits, &values[i], sizeof bits);
        uint16_t hi = bits >> 16, lo = bits & 0xFFFF;
        map->tab_input_registers[2 * i] = little ? lo : hi;
        map->tab_input_registers[2 * i + 1] = little ? hi : lo;
    }
    map->tab_input_registers[8] = 0x0021; /* ready | stopped */
    map->tab_input_registers[9] = 0;
    int server = modbus_tcp_listen(ctx, 1);
    if (server < 0) {
        fprintf(stderr, "listen: %s\n", modbus_strerror(errno));
        return 1;
    }
    struct sockaddr_in addr;
    socklen_t len = sizeof addr;
    getsockname(server, (struct sockaddr *)&addr, &len);
    printf("port %d\n", ntohs(addr.sin_port));
    fflush(stdout);
    uint8_t query[MODBUS_TCP_MAX_ADU_LENGTH];
    for (;;) {
        if (modbus_tcp_accept(ctx, &server) < 0)
            break;
        for (;;) {
            int rc = modbus_receive(ctx, query);
            if (rc == 0)
                continue; /* nothing to answer */
            if (rc < 0)
                break; /* client closed */
            modbus_reply(ctx, query, rc, map);
            map->tab_input_registers[10] = map->tab_registers[3];
            map->tab_input_registers[11]++;
        }
        modbus_close(ctx);
    }
    modbus_mapping_free(map);
    modbus_free(ctx);
    close(server);
    return 0;
}
