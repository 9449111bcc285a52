/* A minimal FMI 2.0 co-simulation host in plain C (like fmusim): no Python in the process.
 *
 *   fmi_host FMU_DIR STOP STEP [options] [[K:]name=value ...]
 *
 * FMU_DIR is an unzipped FMU; its binaries/linux64/<modelIdentifier>.so is dlopen'ed and
 * every instance goes through instantiate / setupExperiment / set parameters /
 * enter and exit initialisation / doStep until STOP / terminate / freeInstance.
 * A parameter override "name=value" applies to every instance, "K:name=value" to instance
 * K only (0-based). Options:
 *   -n N              N instances (default 1), stepped in lock-step on one thread
 *   --threads MODE    main (default): all calls on the main thread; worker: all calls on
 *                     one other thread, joined by main; each: one thread per instance
 *   --no-logging      instantiate with loggingOn = false
 *   --quiet           do not print log messages with status OK
 *   --no-free         do not free the instances (a host that bails out)
 *   --free-fatal      free an instance even after fmi2Fatal (not allowed by the standard)
 *   --finalize        call the library's finalizePythonInterpreter() before returning
 *   --no-dlclose      do not dlclose the library
 *   --retry VAR=DELTA each step is first tried with the Real VAR + DELTA from a state saved
 *                     by fmi2GetFMUstate, then restored (fmi2SetFMUstate, VAR set back) and
 *                     made with VAR as it was: an iterating master's pattern; the outputs
 *                     must be those of a run without --retry
 *   --through-bytes   with --retry, the saved state is serialised (fmi2SerializedFMUstateSize,
 *                     fmi2SerializeFMUstate), freed, and the state restored is the one
 *                     fmi2DeSerializeFMUstate makes of those bytes: a checkpoint
 * Output (stdout, line buffered): the FMU's log as "LOG <instance> <status> <category>:
 * <message>", "FAIL <instance> <function> <status>" for each failed call, then per instance
 * "OUT <instance> <name> <value>" for every Real and Integer output, "DONE <instance> <t>".
 * Exit status: 0 if every instance reached STOP, 2 if any call failed, 1 on a usage or load
 * error.  A non-Python host needs libpython preloaded (LD_PRELOAD) for a pythonfmu FMU.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- the FMI 2.0 types this host needs (fmi2TypesPlatform.h, fmi2FunctionTypes.h) ---- */
typedef void* fmi2Component;
typedef void* fmi2ComponentEnvironment;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef const char* fmi2String;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated }
    fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String,
                                   fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void* (*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void*);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

typedef struct {
    fmi2Component (*instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                 const fmi2CallbackFunctions*, fmi2Boolean, fmi2Boolean);
    void (*freeInstance)(fmi2Component);
    fmi2Status (*setupExperiment)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean,
                                  fmi2Real);
    fmi2Status (*enterInitializationMode)(fmi2Component);
    fmi2Status (*exitInitializationMode)(fmi2Component);
    fmi2Status (*terminate)(fmi2Component);
    fmi2Status (*doStep)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);
    fmi2Status (*getReal)(fmi2Component, const fmi2ValueReference*, size_t, fmi2Real*);
    fmi2Status (*getInteger)(fmi2Component, const fmi2ValueReference*, size_t, fmi2Integer*);
    fmi2Status (*setReal)(fmi2Component, const fmi2ValueReference*, size_t, const fmi2Real*);
    fmi2Status (*setInteger)(fmi2Component, const fmi2ValueReference*, size_t,
                             const fmi2Integer*);
    fmi2Status (*setBoolean)(fmi2Component, const fmi2ValueReference*, size_t,
                             const fmi2Boolean*);
    fmi2Status (*setString)(fmi2Component, const fmi2ValueReference*, size_t, const fmi2String*);
    fmi2Status (*getRealStatus)(fmi2Component, fmi2StatusKind, fmi2Real*);
    fmi2Status (*getFMUstate)(fmi2Component, void**);
    fmi2Status (*setFMUstate)(fmi2Component, void*);
    fmi2Status (*freeFMUstate)(fmi2Component, void**);
    fmi2Status (*serializedFMUstateSize)(fmi2Component, void*, size_t*);
    fmi2Status (*serializeFMUstate)(fmi2Component, void*, char*, size_t);
    fmi2Status (*deSerializeFMUstate)(fmi2Component, const char*, size_t, void**);
} Fmi2Api;

static const char* status_name(int s)
{
    static const char* names[] = {"OK", "Warning", "Discard", "Error", "Fatal", "Pending"};
    return (s >= 0 && s <= 5) ? names[s] : "?";
}

/* ---- options ---- */
static int opt_quiet = 0, opt_logging = 1, opt_free = 1, opt_free_fatal = 0;
static int opt_finalize = 0, opt_dlclose = 1;
static const char* opt_retry = NULL;      /* VAR=DELTA */
static int opt_through_bytes = 0;

/* ---- the model description, parsed just enough ---- */
typedef enum { T_REAL, T_INTEGER, T_BOOLEAN, T_STRING, T_OTHER } VarType;
typedef struct {
    char name[256];
    fmi2ValueReference vr;
    VarType type;
    int output;
} Var;

static Var* vars = NULL;
static int n_vars = 0;
static char model_identifier[256], guid[128];

static int attribute(const char* start, const char* end, const char* key, char* out, size_t n)
{
    char pattern[64];
    snprintf(pattern, sizeof pattern, " %s=\"", key);
    size_t len = strlen(pattern);
    for (const char* p = start; p && p + len < end; p++) {
        p = strstr(p, pattern);
        if (!p || p >= end) return 0;
        const char* v = p + len;
        const char* q = strchr(v, '"');
        if (!q || q > end) return 0;
        size_t m = (size_t)(q - v) < n - 1 ? (size_t)(q - v) : n - 1;
        memcpy(out, v, m);
        out[m] = '\0';
        return 1;
    }
    return 0;
}

static char* read_file(const char* path)
{
    FILE* f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    char* buf = malloc((size_t)n + 1);
    if (buf && fread(buf, 1, (size_t)n, f) != (size_t)n) {
        free(buf);
        buf = NULL;
    }
    fclose(f);
    if (buf) buf[n] = '\0';
    return buf;
}

static int parse_model_description(const char* dir)
{
    char path[PATH_MAX + 64];
    snprintf(path, sizeof path, "%s/modelDescription.xml", dir);
    char* xml = read_file(path);
    if (!xml) {
        fprintf(stderr, "fmi_host: cannot read %s\n", path);
        return -1;
    }
    const char* root = strstr(xml, "<fmiModelDescription");
    const char* cs = strstr(xml, "<CoSimulation");
    if (!root || !cs || !attribute(root, strchr(root, '>'), "guid", guid, sizeof guid)
        || !attribute(cs, strchr(cs, '>'), "modelIdentifier", model_identifier,
                      sizeof model_identifier)) {
        fprintf(stderr, "fmi_host: %s: no co-simulation modelIdentifier or guid\n", path);
        free(xml);
        return -1;
    }
    int cap = 64;
    vars = malloc(cap * sizeof(Var));
    for (const char* p = strstr(xml, "<ScalarVariable"); p; p = strstr(p + 1, "<ScalarVariable")) {
        const char* tag_end = strchr(p, '>');
        if (!tag_end) break;
        if (n_vars == cap) vars = realloc(vars, (cap *= 2) * sizeof(Var));
        Var* v = &vars[n_vars];
        char vr[32] = "", causality[32] = "";
        if (!attribute(p, tag_end, "name", v->name, sizeof v->name)
            || !attribute(p, tag_end, "valueReference", vr, sizeof vr))
            continue;
        attribute(p, tag_end, "causality", causality, sizeof causality);
        v->vr = (fmi2ValueReference)strtoul(vr, NULL, 10);
        v->output = strcmp(causality, "output") == 0;
        const char* t = tag_end + 1;
        while (*t && *t != '<') t++;
        v->type = !strncmp(t, "<Real", 5)      ? T_REAL
                  : !strncmp(t, "<Integer", 8) ? T_INTEGER
                  : !strncmp(t, "<Boolean", 8) ? T_BOOLEAN
                  : !strncmp(t, "<String", 7)  ? T_STRING
                                               : T_OTHER;
        n_vars++;
    }
    free(xml);
    return 0;
}

static const Var* find_var(const char* name)
{
    for (int i = 0; i < n_vars; i++)
        if (strcmp(vars[i].name, name) == 0) return &vars[i];
    return NULL;
}

/* ---- instances ---- */
typedef struct {
    char name[64];
    fmi2Component c;
    fmi2CallbackFunctions callbacks;
    int failed;      /* the last failing status, 0 if none */
    int alive;       /* still stepping */
    double t;
} Instance;

static Fmi2Api api;
static double stop_time, step_size;
static char** overrides;
static int n_overrides;
static char resource_uri[PATH_MAX + 64];

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    if (opt_quiet && status == fmi2OK) return;
    char buf[8192];
    va_list ap;
    va_start(ap, message);
    vsnprintf(buf, sizeof buf, message ? message : "", ap);
    va_end(ap);
    printf("LOG %s %s %s: %s\n", instance ? instance : "?", status_name(status),
           category ? category : "", buf);
    fflush(stdout);
}

/* After a failed call: what the standard still allows.  Returns 1 if the call failed. */
static int check(Instance* in, const char* fn, fmi2Status s)
{
    if (s <= fmi2Warning) return 0;
    printf("FAIL %s %s %s\n", in->name, fn, status_name(s));
    fflush(stdout);
    in->failed = s;
    in->alive = 0;
    return 1;
}

static int set_override(Instance* in, int index, const char* spec)
{
    const char* eq = strchr(spec, '=');
    const char* colon = strchr(spec, ':');
    if (colon && colon < eq) {
        if (atoi(spec) != index) return 0;
        spec = colon + 1;
    }
    char name[256];
    size_t n = (size_t)(eq - spec) < sizeof name - 1 ? (size_t)(eq - spec) : sizeof name - 1;
    memcpy(name, spec, n);
    name[n] = '\0';
    const char* value = eq + 1;
    const Var* v = find_var(name);
    if (!v) {
        fprintf(stderr, "fmi_host: no variable named %s\n", name);
        return -1;
    }
    fmi2Status s;
    if (v->type == T_REAL) {
        double x = strtod(value, NULL);
        s = api.setReal(in->c, &v->vr, 1, &x);
    } else if (v->type == T_INTEGER) {
        int x = (int)strtol(value, NULL, 10);
        s = api.setInteger(in->c, &v->vr, 1, &x);
    } else if (v->type == T_BOOLEAN) {
        int x = !strcmp(value, "true") || !strcmp(value, "1");
        s = api.setBoolean(in->c, &v->vr, 1, &x);
    } else {
        s = api.setString(in->c, &v->vr, 1, &value);
    }
    return check(in, v->type == T_REAL ? "fmi2SetReal" : "fmi2Set<Integer|Boolean|String>", s);
}

static void start(Instance* in, int index)
{
    snprintf(in->name, sizeof in->name, "cone%d", index);
    in->callbacks.logger = logger;
    in->callbacks.allocateMemory = calloc;
    in->callbacks.freeMemory = free;
    in->callbacks.stepFinished = NULL;
    in->callbacks.componentEnvironment = in;
    in->failed = 0;
    in->alive = 0;
    in->t = 0.0;
    in->c = api.instantiate(in->name, fmi2CoSimulation, guid, resource_uri, &in->callbacks,
                            0, opt_logging);
    if (!in->c) {
        printf("FAIL %s fmi2Instantiate NULL\n", in->name);
        in->failed = fmi2Fatal;
        return;
    }
    in->alive = 1;
    if (check(in, "fmi2SetupExperiment", api.setupExperiment(in->c, 0, 0.0, 0.0, 1, stop_time)))
        return;
    for (int k = 0; k < n_overrides; k++)
        if (set_override(in, index, overrides[k])) return;
    if (check(in, "fmi2EnterInitializationMode", api.enterInitializationMode(in->c))) return;
    check(in, "fmi2ExitInitializationMode", api.exitInitializationMode(in->c));
}

/* --through-bytes: *state replaced by the state deserialised from its bytes. */
static int through_bytes(Instance* in, void** state)
{
    size_t size = 0;
    if (check(in, "fmi2SerializedFMUstateSize",
              api.serializedFMUstateSize(in->c, *state, &size))) return 1;
    char* bytes = malloc(size ? size : 1);
    if (check(in, "fmi2SerializeFMUstate", api.serializeFMUstate(in->c, *state, bytes, size)) ||
        check(in, "fmi2FreeFMUstate", api.freeFMUstate(in->c, state))) {
        free(bytes);
        return 1;
    }
    *state = NULL;
    fmi2Status s = api.deSerializeFMUstate(in->c, bytes, size, state);
    free(bytes);
    return check(in, "fmi2DeSerializeFMUstate", s);
}

/* The trial of --retry: VAR + DELTA from a saved state, then the state and VAR restored. */
static int retry(Instance* in, double t)
{
    const char* eq = strchr(opt_retry, '=');
    char name[256];
    size_t n = (size_t)(eq - opt_retry) < sizeof name - 1 ? (size_t)(eq - opt_retry)
                                                          : sizeof name - 1;
    memcpy(name, opt_retry, n);
    name[n] = '\0';
    const Var* v = find_var(name);
    if (!v || v->type != T_REAL) {
        fprintf(stderr, "fmi_host: --retry: no Real variable named %s\n", name);
        exit(1);
    }
    double x, trial;
    void* saved = NULL;
    if (check(in, "fmi2GetReal", api.getReal(in->c, &v->vr, 1, &x))) return 1;
    if (check(in, "fmi2GetFMUstate", api.getFMUstate(in->c, &saved))) return 1;
    if (opt_through_bytes && through_bytes(in, &saved)) return 1;
    trial = x + strtod(eq + 1, NULL);
    if (check(in, "fmi2SetReal", api.setReal(in->c, &v->vr, 1, &trial))) return 1;
    fmi2Status s = api.doStep(in->c, t, step_size, 1);
    printf("TRIAL %s t=%.17g %s\n", in->name, t, status_name(s));
    if (s > fmi2Discard && check(in, "fmi2DoStep (trial)", s)) return 1;
    if (check(in, "fmi2SetFMUstate", api.setFMUstate(in->c, saved))) return 1;
    if (check(in, "fmi2FreeFMUstate", api.freeFMUstate(in->c, &saved))) return 1;
    return check(in, "fmi2SetReal", api.setReal(in->c, &v->vr, 1, &x));
}

static void step(Instance* in, long k)
{
    if (!in->alive) return;
    double t = k * step_size;
    if (opt_retry && retry(in, t)) return;
    fmi2Status s = api.doStep(in->c, t, step_size, 1);
    if (check(in, "fmi2DoStep", s)) {
        double last = NAN;
        if (s == fmi2Discard && api.getRealStatus)
            api.getRealStatus(in->c, fmi2LastSuccessfulTime, &last);
        printf("STOPPED %s t=%.17g lastSuccessfulTime=%.17g\n", in->name, t, last);
        return;
    }
    in->t = (k + 1) * step_size;
}

static void finish(Instance* in)
{
    if (!in->c) return;
    if (!in->failed || in->failed == fmi2Discard) {
        for (int i = 0; i < n_vars; i++) {
            const Var* v = &vars[i];
            if (!v->output) continue;
            if (v->type == T_REAL) {
                double x;
                if (api.getReal(in->c, &v->vr, 1, &x) == fmi2OK)
                    printf("OUT %s %s %.17g\n", in->name, v->name, x);
            } else if (v->type == T_INTEGER) {
                int x;
                if (api.getInteger(in->c, &v->vr, 1, &x) == fmi2OK)
                    printf("OUT %s %s %d\n", in->name, v->name, x);
            }
        }
        check(in, "fmi2Terminate", api.terminate(in->c));
    }
    printf("DONE %s %.17g\n", in->name, in->t);
    fflush(stdout);
    if (opt_free && (in->failed != fmi2Fatal || opt_free_fatal)) {
        api.freeInstance(in->c);
        in->c = NULL;
    }
}

static long n_steps(void)
{
    return (long)ceil(stop_time / step_size - 1e-9);
}

static void run_lockstep(Instance* ins, int n)
{
    for (int i = 0; i < n; i++) start(&ins[i], i);
    long steps = n_steps();
    for (long k = 0; k < steps; k++)
        for (int i = 0; i < n; i++) step(&ins[i], k);
    for (int i = 0; i < n; i++) finish(&ins[i]);
}

typedef struct {
    Instance* ins;
    int n, index;
} Job;

static void* lockstep_thread(void* arg)
{
    Job* job = arg;
    run_lockstep(job->ins, job->n);
    return NULL;
}

static void* instance_thread(void* arg)
{
    Job* job = arg;
    Instance* in = &job->ins[job->index];
    start(in, job->index);
    long steps = n_steps();
    for (long k = 0; k < steps; k++) step(in, k);
    finish(in);
    return NULL;
}

static void* symbol(void* lib, const char* name, int required)
{
    void* f = dlsym(lib, name);
    if (!f && required) {
        fprintf(stderr, "fmi_host: %s: %s\n", name, dlerror());
        exit(1);
    }
    return f;
}

int main(int argc, char** argv)
{
    setvbuf(stdout, NULL, _IOLBF, 0);
    if (argc < 4) {
        fprintf(stderr, "usage: %s FMU_DIR STOP STEP [-n N] [--threads main|worker|each] "
                        "[--no-logging] [--quiet] [--no-free] [--free-fatal] [--finalize] "
                        "[--no-dlclose] [--retry VAR=DELTA] [[K:]name=value ...]\n", argv[0]);
        return 1;
    }
    char dir[PATH_MAX];
    if (!realpath(argv[1], dir)) {
        perror(argv[1]);
        return 1;
    }
    stop_time = strtod(argv[2], NULL);
    step_size = strtod(argv[3], NULL);
    if (!(step_size > 0) || !(stop_time >= 0)) {
        fprintf(stderr, "fmi_host: STOP must be >= 0 and STEP > 0\n");
        return 1;
    }
    int n = 1;
    const char* threads = "main";
    overrides = calloc((size_t)argc, sizeof(char*));
    for (int i = 4; i < argc; i++) {
        const char* a = argv[i];
        if (!strcmp(a, "-n") && i + 1 < argc) n = atoi(argv[++i]);
        else if (!strcmp(a, "--threads") && i + 1 < argc) threads = argv[++i];
        else if (!strcmp(a, "--no-logging")) opt_logging = 0;
        else if (!strcmp(a, "--quiet")) opt_quiet = 1;
        else if (!strcmp(a, "--no-free")) opt_free = 0;
        else if (!strcmp(a, "--free-fatal")) opt_free_fatal = 1;
        else if (!strcmp(a, "--finalize")) opt_finalize = 1;
        else if (!strcmp(a, "--no-dlclose")) opt_dlclose = 0;
        else if (!strcmp(a, "--through-bytes")) opt_through_bytes = 1;
        else if (!strcmp(a, "--retry") && i + 1 < argc && strchr(argv[i + 1], '='))
            opt_retry = argv[++i];
        else if (strchr(a, '=')) overrides[n_overrides++] = argv[i];
        else {
            fprintf(stderr, "fmi_host: unknown option %s\n", a);
            return 1;
        }
    }
    if (n < 1) n = 1;
    if (parse_model_description(dir)) return 1;
    snprintf(resource_uri, sizeof resource_uri, "file://%s/resources", dir);

    char lib_path[PATH_MAX + 320];
    snprintf(lib_path, sizeof lib_path, "%s/binaries/linux64/%s.so", dir, model_identifier);
    void* lib = dlopen(lib_path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "fmi_host: %s\n", dlerror());
        return 1;
    }
    api.instantiate = symbol(lib, "fmi2Instantiate", 1);
    api.freeInstance = symbol(lib, "fmi2FreeInstance", 1);
    api.setupExperiment = symbol(lib, "fmi2SetupExperiment", 1);
    api.enterInitializationMode = symbol(lib, "fmi2EnterInitializationMode", 1);
    api.exitInitializationMode = symbol(lib, "fmi2ExitInitializationMode", 1);
    api.terminate = symbol(lib, "fmi2Terminate", 1);
    api.doStep = symbol(lib, "fmi2DoStep", 1);
    api.getReal = symbol(lib, "fmi2GetReal", 1);
    api.getInteger = symbol(lib, "fmi2GetInteger", 1);
    api.setReal = symbol(lib, "fmi2SetReal", 1);
    api.setInteger = symbol(lib, "fmi2SetInteger", 1);
    api.setBoolean = symbol(lib, "fmi2SetBoolean", 1);
    api.setString = symbol(lib, "fmi2SetString", 1);
    api.getRealStatus = symbol(lib, "fmi2GetRealStatus", 0);
    api.getFMUstate = symbol(lib, "fmi2GetFMUstate", opt_retry != NULL);
    api.setFMUstate = symbol(lib, "fmi2SetFMUstate", opt_retry != NULL);
    api.freeFMUstate = symbol(lib, "fmi2FreeFMUstate", opt_retry != NULL);
    api.serializedFMUstateSize = symbol(lib, "fmi2SerializedFMUstateSize", opt_through_bytes);
    api.serializeFMUstate = symbol(lib, "fmi2SerializeFMUstate", opt_through_bytes);
    api.deSerializeFMUstate = symbol(lib, "fmi2DeSerializeFMUstate", opt_through_bytes);

    Instance* ins = calloc((size_t)n, sizeof(Instance));
    if (!strcmp(threads, "main")) {
        run_lockstep(ins, n);
    } else if (!strcmp(threads, "worker")) {
        pthread_t th;
        Job job = {ins, n, 0};
        pthread_create(&th, NULL, lockstep_thread, &job);
        pthread_join(th, NULL);
    } else if (!strcmp(threads, "each")) {
        pthread_t* th = calloc((size_t)n, sizeof(pthread_t));
        Job* jobs = calloc((size_t)n, sizeof(Job));
        for (int i = 0; i < n; i++) {
            jobs[i] = (Job){ins, n, i};
            pthread_create(&th[i], NULL, instance_thread, &jobs[i]);
        }
        for (int i = 0; i < n; i++) pthread_join(th[i], NULL);
    } else {
        fprintf(stderr, "fmi_host: --threads main|worker|each\n");
        return 1;
    }

    int rc = 0;
    for (int i = 0; i < n; i++)
        if (ins[i].failed) rc = 2;
    if (opt_finalize) {
        void (*fin)(void) = (void (*)(void))symbol(lib, "finalizePythonInterpreter", 0);
        if (fin) fin();
    }
    if (opt_dlclose) dlclose(lib);
    printf("EXIT %d\n", rc);
    fflush(stdout);
    return rc;
}
