// Server-sent events over fetch, for when a token must go with them: EventSource cannot send
// an Authorization header. The same surface as EventSource, as far as the viewer uses it.
export class TokenEventSource extends EventTarget {
  static CLOSED = 2;

  constructor(url, headers) {
    super();
    this.url = url;
    this.headers = { ...headers, Accept: "text/event-stream" };
    this.readyState = 0;
    this.lastEventId = "";
    this.onerror = null;
    this.controller = new AbortController();
    this.run();
  }

  close() {
    this.readyState = TokenEventSource.CLOSED;
    this.controller.abort();
  }

  async run() {
    while (this.readyState !== TokenEventSource.CLOSED) {
      try {
        // as EventSource does: a reconnection says where the stream left off, and the server
        // replays what was missed
        const headers = this.lastEventId ? { ...this.headers, "Last-Event-ID": this.lastEventId } : this.headers;
        const response = await fetch(this.url, { headers, signal: this.controller.signal });
        if (!response.ok) {
          this.readyState = TokenEventSource.CLOSED; // a refusal: as EventSource, no retry
          this.onerror?.(new Event("error"));
          return;
        }
        this.readyState = 1;
        await this.read(response.body.pipeThrough(new TextDecoderStream()).getReader());
      } catch (error) {
        if (this.readyState === TokenEventSource.CLOSED) return;
      }
      if (this.readyState === TokenEventSource.CLOSED) return;
      this.readyState = 0; // a hiccup: reconnect after a moment, as EventSource does
      this.onerror?.(new Event("error"));
      await new Promise((resolve) => setTimeout(resolve, 1000));
    }
  }

  async read(reader) {
    let buffer = "";
    for (;;) {
      const { value, done } = await reader.read();
      if (done) return;
      buffer += value;
      let end;
      while ((end = buffer.search(/\r?\n\r?\n/)) >= 0) {
        this.dispatch(buffer.slice(0, end));
        buffer = buffer.slice(buffer.slice(end).match(/^\r?\n\r?\n/)[0].length + end);
      }
    }
  }

  dispatch(block) {
    let type = "message";
    const data = [];
    for (const line of block.split(/\r?\n/)) {
      if (line.startsWith(":")) continue; // a keep-alive comment
      const colon = line.indexOf(":");
      const field = colon < 0 ? line : line.slice(0, colon);
      const value = colon < 0 ? "" : line.slice(colon + 1).replace(/^ /, "");
      if (field === "event") type = value;
      else if (field === "data") data.push(value);
      else if (field === "id") this.lastEventId = value;
    }
    if (data.length) this.dispatchEvent(new MessageEvent(type, { data: data.join("\n") }));
  }
}
