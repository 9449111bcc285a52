/* A C program driving an FMU through libcosim's C library (libcosimc), the way cosim-cli
 * runs a single FMU: N instances of the FMU in one execution, a last-value observer, run to a
 * stop time, print the outputs.  No Python in the process.
 *
 *   cosim_host FMU STOP STEP [-n N] [--log-level L] [--no-log-setup] [[K:]name=value ...]
 *
 * FMU is a .fmu file; STOP and STEP are in seconds (libcosim counts integer nanoseconds).
 * Log levels: trace, debug, info, warning (default, as cosim-cli), error; --no-log-setup
 * leaves Boost.Log as the library sets it up (no filter).  A parameter override
 * "name=value" applies to every instance, "K:name=value" to instance K (0-based).
 * Output: libcosim's log (its console sink), then "OUT <instance> <name> <value>" for every
 * Real and Integer output of every instance and "DONE <t>", or "FAIL <function>: <code>
 * <message>" and "DONE <t>" when the execution stops early.
 * Exit status: 0 if the execution reached STOP, 2 if it stopped on an error, 1 on a set-up
 * error.  Link with -lcosimc (the library of the libcosimpy wheel); a pythonfmu FMU needs
 * libpython preloaded (LD_PRELOAD).
 */
#include <inttypes.h>
#include <math.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- the part of libcosimc's API (cosim.h, libcosimc 0.11) used here ---- */
typedef int64_t cosim_time_point;
typedef int64_t cosim_duration;
typedef uint32_t cosim_value_reference;
typedef int cosim_slave_index;
typedef struct cosim_execution_s cosim_execution;
typedef struct cosim_slave_s cosim_slave;
typedef struct cosim_observer_s cosim_observer;
enum { NAME_MAX_SIZE = 1024 };
typedef struct {
    char name[NAME_MAX_SIZE];
    cosim_value_reference reference;
    int type;        /* 0 real, 1 integer, 2 string, 3 boolean */
    int causality;   /* 0 input, 1 parameter, 2 output, ... */
    int variability;
} cosim_variable_description;
typedef struct {
    cosim_time_point current_time;
    int state;
    int error_code;
    double total_average_real_time_factor;
    double rolling_average_real_time_factor;
    double real_time_factor_target;
    int is_real_time_simulation;
    int steps_to_monitor;
} cosim_execution_status;

int cosim_last_error_code(void);
const char* cosim_last_error_message(void);
cosim_execution* cosim_execution_create(cosim_time_point startTime, cosim_duration stepSize);
int cosim_execution_destroy(cosim_execution* execution);
cosim_slave* cosim_local_slave_create(const char* fmuPath, const char* instanceName);
int cosim_local_slave_destroy(cosim_slave* slave);
cosim_slave_index cosim_execution_add_slave(cosim_execution* execution, cosim_slave* slave);
int cosim_execution_simulate_until(cosim_execution* execution, cosim_time_point targetTime);
int cosim_execution_get_status(cosim_execution* execution, cosim_execution_status* status);
int cosim_slave_get_num_variables(cosim_execution* execution, cosim_slave_index slave);
int cosim_slave_get_variables(cosim_execution* execution, cosim_slave_index slave,
                              cosim_variable_description variables[], size_t numVariables);
int cosim_execution_set_real_initial_value(cosim_execution*, cosim_slave_index,
                                           cosim_value_reference, double);
int cosim_execution_set_integer_initial_value(cosim_execution*, cosim_slave_index,
                                              cosim_value_reference, int);
int cosim_execution_set_boolean_initial_value(cosim_execution*, cosim_slave_index,
                                              cosim_value_reference, bool);
int cosim_execution_set_string_initial_value(cosim_execution*, cosim_slave_index,
                                             cosim_value_reference, char*);
cosim_observer* cosim_last_value_observer_create(void);
int cosim_observer_destroy(cosim_observer* observer);
int cosim_execution_add_observer(cosim_execution* execution, cosim_observer* observer);
int cosim_observer_slave_get_real(cosim_observer*, cosim_slave_index,
                                  const cosim_value_reference[], size_t, double[]);
int cosim_observer_slave_get_integer(cosim_observer*, cosim_slave_index,
                                     const cosim_value_reference[], size_t, int[]);
int cosim_log_setup_simple_console_logging(void);
void cosim_log_set_output_level(int level);

static int level_of(const char* name)
{
    static const char* names[] = {"trace", "debug", "info", "warning", "error", "fatal"};
    for (int i = 0; i < 6; i++)
        if (!strcmp(name, names[i])) return i;
    fprintf(stderr, "cosim_host: unknown log level %s\n", name);
    exit(1);
}

static void fail(const char* what)
{
    printf("FAIL %s: %d %s\n", what, cosim_last_error_code(), cosim_last_error_message());
    fflush(stdout);
}

typedef struct {
    cosim_slave_index index;
    char name[64];
    int n_vars;
    cosim_variable_description* vars;
} Slave;

static const cosim_variable_description* find_var(const Slave* s, const char* name)
{
    for (int i = 0; i < s->n_vars; i++)
        if (!strcmp(s->vars[i].name, name)) return &s->vars[i];
    return NULL;
}

static int set_initial(cosim_execution* ex, const Slave* s, int k, const char* spec)
{
    const char* eq = strchr(spec, '=');
    const char* colon = strchr(spec, ':');
    if (colon && colon < eq) {
        if (atoi(spec) != k) return 0;
        spec = colon + 1;
    }
    char name[NAME_MAX_SIZE];
    size_t n = (size_t)(eq - spec) < sizeof name - 1 ? (size_t)(eq - spec) : sizeof name - 1;
    memcpy(name, spec, n);
    name[n] = '\0';
    const char* value = eq + 1;
    const cosim_variable_description* v = find_var(s, name);
    if (!v) {
        fprintf(stderr, "cosim_host: no variable named %s\n", name);
        return -1;
    }
    int rc;
    switch (v->type) {
        case 0: rc = cosim_execution_set_real_initial_value(ex, s->index, v->reference,
                                                            strtod(value, NULL)); break;
        case 1: rc = cosim_execution_set_integer_initial_value(ex, s->index, v->reference,
                                                               (int)strtol(value, NULL, 10));
                break;
        case 3: rc = cosim_execution_set_boolean_initial_value(
                         ex, s->index, v->reference, !strcmp(value, "true") || !strcmp(value, "1"));
                break;
        default: rc = cosim_execution_set_string_initial_value(ex, s->index, v->reference,
                                                               (char*)value);
    }
    if (rc != 0) fail("cosim_execution_set_*_initial_value");
    return rc;
}

int main(int argc, char** argv)
{
    setvbuf(stdout, NULL, _IOLBF, 0);
    if (argc < 4) {
        fprintf(stderr, "usage: %s FMU STOP STEP [-n N] [--log-level L] [--no-log-setup] "
                        "[[K:]name=value ...]\n", argv[0]);
        return 1;
    }
    const char* fmu = argv[1];
    double stop = strtod(argv[2], NULL), step = strtod(argv[3], NULL);
    int n = 1, level = 3, log_setup = 1;
    char** overrides = calloc((size_t)argc, sizeof(char*));
    int n_overrides = 0;
    for (int i = 4; i < argc; i++) {
        if (!strcmp(argv[i], "-n") && i + 1 < argc) n = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--log-level") && i + 1 < argc) level = level_of(argv[++i]);
        else if (!strcmp(argv[i], "--no-log-setup")) log_setup = 0;
        else if (strchr(argv[i], '=')) overrides[n_overrides++] = argv[i];
        else {
            fprintf(stderr, "cosim_host: unknown option %s\n", argv[i]);
            return 1;
        }
    }
    if (n < 1 || !(step > 0) || !(stop >= 0)) {
        fprintf(stderr, "cosim_host: need N >= 1, STEP > 0, STOP >= 0\n");
        return 1;
    }
    if (log_setup) {
        cosim_log_setup_simple_console_logging();
        cosim_log_set_output_level(level);
    }
    const cosim_duration step_ns = (cosim_duration)llround(step * 1e9);
    const cosim_time_point stop_ns = (cosim_time_point)llround(stop * 1e9);
    cosim_execution* ex = cosim_execution_create(0, step_ns);
    if (!ex) {
        fail("cosim_execution_create");
        return 1;
    }
    cosim_slave** locals = calloc((size_t)n, sizeof(cosim_slave*));
    Slave* slaves = calloc((size_t)n, sizeof(Slave));
    for (int k = 0; k < n; k++) {
        Slave* s = &slaves[k];
        snprintf(s->name, sizeof s->name, "cone%d", k);
        locals[k] = cosim_local_slave_create(fmu, s->name);
        if (!locals[k]) {
            fail("cosim_local_slave_create");
            return 1;
        }
        s->index = cosim_execution_add_slave(ex, locals[k]);
        if (s->index < 0) {
            fail("cosim_execution_add_slave");
            return 1;
        }
        s->n_vars = cosim_slave_get_num_variables(ex, s->index);
        s->vars = calloc((size_t)s->n_vars, sizeof(cosim_variable_description));
        cosim_slave_get_variables(ex, s->index, s->vars, (size_t)s->n_vars);
        for (int j = 0; j < n_overrides; j++)
            if (set_initial(ex, s, k, overrides[j])) return 1;
    }
    cosim_observer* observer = cosim_last_value_observer_create();
    if (!observer || cosim_execution_add_observer(ex, observer)) {
        fail("cosim_execution_add_observer");
        return 1;
    }

    const int rc = cosim_execution_simulate_until(ex, stop_ns);
    if (rc != 1) fail("cosim_execution_simulate_until");
    cosim_execution_status status;
    cosim_execution_get_status(ex, &status);
    if (rc == 1) {
        for (int k = 0; k < n; k++) {
            const Slave* s = &slaves[k];
            for (int i = 0; i < s->n_vars; i++) {
                const cosim_variable_description* v = &s->vars[i];
                if (v->causality != 2) continue;
                if (v->type == 0) {
                    double x;
                    if (!cosim_observer_slave_get_real(observer, s->index, &v->reference, 1, &x))
                        printf("OUT %s %s %.17g\n", s->name, v->name, x);
                } else if (v->type == 1) {
                    int x;
                    if (!cosim_observer_slave_get_integer(observer, s->index, &v->reference, 1,
                                                          &x))
                        printf("OUT %s %s %d\n", s->name, v->name, x);
                }
            }
        }
    }
    printf("DONE %.17g\n", status.current_time / 1e9);
    fflush(stdout);

    cosim_execution_destroy(ex);
    cosim_observer_destroy(observer);
    for (int k = 0; k < n; k++) cosim_local_slave_destroy(locals[k]);
    printf("EXIT %d\n", rc == 1 ? 0 : 2);
    fflush(stdout);
    return rc == 1 ? 0 : 2;
}
