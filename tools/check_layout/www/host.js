// Host of Foxglove Studio's App (studio-base 1.48): the layout given by ?layout=
// (held in an in-memory layout storage under the id "check") and the MCAP given
// by ?mcap=, read over HTTP range requests (data source "remote-file"); ?time=
// (RFC 3339) seeks there.
(async function () {
  const q = new URLSearchParams(location.search);
  const layout = await (await fetch("/" + q.get("layout"))).json();
  const now = new Date().toISOString();
  const store = new Map([
    ["check", { id: "check", name: "pignav", permission: "CREATOR_WRITE",
      baseline: { data: layout, savedAt: now }, working: undefined, syncInfo: undefined }],
  ]);
  const layoutStorage = {
    async list() { return [...store.values()]; },
    async get(_ns, id) { return store.get(id); },
    async put(_ns, l) { store.set(l.id, l); return l; },
    async delete(_ns, id) { store.delete(id); },
    async importLayouts() {},
    async migrateUnnamespacedLayouts() {},
  };
  const cfg = new Map([
    ["telemetry.telemetryEnabled", false],
    ["telemetry.crashReportingEnabled", false],
    ["ui.open-dialog-startup", false],
    ["hideSignInPrompt", true],
    ["launchPreference", "web"],
  ]);
  const listeners = new Map();
  const appConfiguration = {
    get: (k) => cfg.get(k),
    set: async (k, v) => { cfg.set(k, v); (listeners.get(k) || []).forEach((f) => f(v)); },
    addChangeListener: (k, cb) => { listeners.set(k, [...(listeners.get(k) || []), cb]); },
    removeChangeListener: (k, cb) => { listeners.set(k, (listeners.get(k) || []).filter((f) => f !== cb)); },
  };
  const mcapUrl = location.origin + "/" + q.get("mcap");
  const deepLink = location.origin + "/?" + (q.get("time") ? "time=" + encodeURIComponent(q.get("time")) + "&" : "") +
    "ds=remote-file&ds.url=" + encodeURIComponent(mcapUrl) + "&layoutId=check";
  history.replaceState(undefined, "", deepLink);
  ReactDOM.render(
    React.createElement(window.App, {
      deepLinks: [deepLink], appConfiguration, layoutStorage, extensionLoaders: [], enableGlobalCss: true,
      dataSources: [new window.RemoteDataSourceFactory()],
    }),
    document.getElementById("root"));
})().catch((e) => console.error("host: " + e));
