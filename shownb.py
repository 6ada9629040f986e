import sys, nbformat
nb=nbformat.read(sys.argv[1], as_version=4)
for i,c in enumerate(nb.cells):
    print(f"----- [{i}] {c.cell_type}")
    print(c.source)
    if c.cell_type=='code':
        for o in c.get('outputs',[]):
            if o.output_type=='stream': print(">>", o.text[:3000])
            elif o.output_type in ('execute_result','display_data'):
                d=o.get('data',{})
                if 'text/plain' in d and 'image/png' not in d: print(">>", d['text/plain'][:2000])
                if 'image/png' in d: print(">> [image]")
            elif o.output_type=='error': print(">> ERROR", o.ename, o.evalue)
