/* Host test driver for the device C runtime under AddressSanitizer: every payload in an
 * exactly sized heap block, every arena exactly arena_needed bytes, so any read or write
 * outside them aborts. Input file: repeated [uint32 little-endian length][payload bytes].
 * Prints one line per payload: the init status, then (status 0) the invoke status,
 * the class and the int8 logits of a window filled from the window file. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "pluto_detector.h"

static unsigned char *slurp(const char *path, long *n)
{
    FILE *f = fopen(path, "rb");
    unsigned char *buf;
    if (f == NULL) return NULL;
    fseek(f, 0, SEEK_END);
    *n = ftell(f);
    fseek(f, 0, SEEK_SET);
    buf = malloc((size_t)(*n > 0 ? *n : 1));
    if (buf == NULL || fread(buf, 1, (size_t)*n, f) != (size_t)*n) exit(3);
    fclose(f);
    return buf;
}

int main(int argc, char **argv)
{
    long n_all = 0, n_win = 0, pos = 0;
    unsigned char *all, *win;
    if (argc != 3) return 2;
    all = slurp(argv[1], &n_all);
    win = slurp(argv[2], &n_win);
    if (all == NULL || win == NULL || n_win < 1) return 2;
    while (pos + 4 <= n_all) {
        pluto_detector_t det;
        uint32_t len = (uint32_t)all[pos] | ((uint32_t)all[pos + 1] << 8)
                       | ((uint32_t)all[pos + 2] << 16) | ((uint32_t)all[pos + 3] << 24);
        uint8_t *payload = malloc(len ? len : 1), *arena;
        int rc;
        pos += 4;
        memcpy(payload, all + pos, len);
        pos += (long)len;
        rc = pluto_detector_init(&det, payload, len, NULL, 0);
        if (rc == PLUTO_E_ARENA) {
            arena = malloc(det.arena_needed ? det.arena_needed : 1);
            rc = pluto_detector_init(&det, payload, len, arena, det.arena_needed);
        } else {
            arena = NULL;
        }
        printf("%d", rc);
        if (rc == PLUTO_OK) {
            int8_t *x = malloc(det.input_bytes), *y = malloc(det.output_bytes);
            uint32_t i, cls = 0;
            for (i = 0; i < det.input_bytes; ++i) x[i] = (int8_t)win[i % (uint32_t)n_win];
            rc = pluto_detector_invoke(&det, x, det.input_bytes, y, det.output_bytes, &cls);
            printf(" %d %u", rc, (unsigned)cls);
            for (i = 0; i < det.output_bytes; ++i) printf(" %d", y[i]);
            free(x);
            free(y);
        }
        printf("\n");
        free(arena);
        free(payload);
    }
    free(all);
    free(win);
    return 0;
}
